// A gRPC client in another language: Node's @grpc/grpc-js with the proto as it ships
// (proto/sattn/v1/predictor.proto, loaded at run time, the options deploy/README.md names).
// Usage: node client.js HOST:PORT PROTO_DIR. Prints one JSON object of what it saw; the test
// (tests/client/test_node_client.py) judges it.
"use strict";

const grpc = require("@grpc/grpc-js");
const protoLoader = require("@grpc/proto-loader");
const protobuf = require("protobufjs");
const path = require("path");

const [target, protoDir] = process.argv.slice(2);
const def = protoLoader.loadSync("sattn/v1/predictor.proto", {
  keepCase: true, defaults: true, longs: Number, oneofs: true, includeDirs: [path.resolve(protoDir)],
});
const { Predictor } = grpc.loadPackageDefinition(def).sattn.v1;
const stub = new Predictor(target, grpc.credentials.createInsecure());

// google.rpc.Status and the details the server sends, by hand (no google protos needed)
const rpc = protobuf.Root.fromJSON({ nested: {
  Any: { fields: { type_url: { type: "string", id: 1 }, value: { type: "bytes", id: 2 } } },
  Status: { fields: { code: { type: "int32", id: 1 }, message: { type: "string", id: 2 },
                      details: { rule: "repeated", type: "Any", id: 3 } } },
  FieldViolation: { fields: { field: { type: "string", id: 1 },
                              description: { type: "string", id: 2 } } },
  BadRequest: { fields: { field_violations: { rule: "repeated", type: "FieldViolation",
                                              id: 1 } } },
} });

function richError(err) {
  const bin = err.metadata && err.metadata.get("grpc-status-details-bin")[0];
  const out = { code: err.code, details: err.details, bad_fields: [] };
  if (bin) {
    const status = rpc.lookupType("Status").decode(bin);
    for (const d of status.details) {
      if (d.type_url.endsWith("google.rpc.BadRequest")) {
        const br = rpc.lookupType("BadRequest").decode(d.value);
        out.bad_fields.push(...br.field_violations.map((v) => v.field));
      }
    }
  }
  return out;
}

function unary(method, request, metadata) {
  return new Promise((resolve) => {
    const md = new grpc.Metadata();
    for (const [k, v] of Object.entries(metadata || {})) md.add(k, v);
    stub[method](request, md, { deadline: Date.now() + 10000 }, (err, reply) => {
      resolve(err ? { error: richError(err) } : { reply });
    });
  });
}

function stream(sessionId, frames) {
  return new Promise((resolve) => {
    const md = new grpc.Metadata();
    md.add("x-sattn-session", sessionId);
    const call = stub.StreamFrames(md, { deadline: Date.now() + 30000 });
    const updates = [];
    call.on("data", (u) => {
      updates.push(u);
      if (updates.length < frames.length) call.write(frames[updates.length]);
      else call.end();
    });
    call.on("error", (err) => resolve({ updates, error: richError(err) }));
    call.on("end", () => resolve({ updates }));
    call.write(frames[0]);  // one frame, its update, the next: as a robot at 10 Hz
  });
}

async function main() {
  const seen = {};
  const window = { agents: [0, 1, 2].map((i) => ({
    id: `p${i}`,
    positions: Array.from({ length: 8 }, (_, k) => (
      k === 2 && i === 1 ? { missing: true } : { x: 0.4 * k + i, y: 0.3 * i })),
  })), samples: 2, modes: 3 };
  const p = await unary("Predict", window);
  seen.predict = p.error || {
    agents: p.reply.agents.map((a) => a.id), points: p.reply.agents[0].mean.length,
    samples: p.reply.agents[0].samples.length, modes: p.reply.agents[0].modes.length,
    mode_p: p.reply.agents[0].modes.reduce((s, m) => s + m.p, 0),
    attention: Object.keys(p.reply.agents[0].attention).sort(),
  };
  const sid = "node-client-1";
  const md = { "x-sattn-session": sid };
  seen.create = (await unary("CreateSession", { session_id: sid }, md)).reply;
  const frames = Array.from({ length: 10 }, (_, k) => ({
    session_id: sid, t: 0.1 * k,
    detections: [{ id: "a", x: 0.1 * k, y: 0 }, { id: "b", x: 2, y: 0.05 * k }],
  }));
  frames.push({ session_id: sid, t: 1.0, detections: [{ id: "a", x: NaN, y: 0 }] });
  const s = await stream(sid, frames);
  seen.stream = { n: s.updates.length, error: s.error || null,
                  steps: s.updates.map((u) => u.steps),
                  agents: s.updates[9] && s.updates[9].prediction.agents.map((a) => a.id),
                  last_error: s.updates[10] && s.updates[10].error };
  const push = await unary("PushFrame", { session_id: sid, t: 1.1, detections: [] }, md);
  seen.push = push.error || { steps: push.reply.steps, session_id: push.reply.session_id };
  seen.get = (await unary("GetSession", { session_id: sid }, md)).reply;
  seen.not_found = (await unary("GetSession", { session_id: "nope" },
                                { "x-sattn-session": "nope" })).error;
  seen.bad_window = (await unary("Predict", { agents: [{ id: "a", positions: Array(9).fill(
    { x: 0, y: 0 }) }] })).error;
  seen.deleted = (await unary("DeleteSession", { session_id: sid }, md)).reply;
  process.stdout.write(JSON.stringify(seen) + "\n");
  stub.close();
}

main().catch((e) => { process.stderr.write(String(e.stack || e) + "\n"); process.exit(1); });
