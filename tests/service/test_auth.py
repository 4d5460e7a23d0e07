"""API keys and TLS on real servers, through raw clients and through the SDK."""

from __future__ import annotations

import datetime
import ipaddress
import ssl
from pathlib import Path

import grpc
import httpx
import pytest
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID
from grpc_health.v1 import health_pb2, health_pb2_grpc
from sattn_client import Client, Unauthenticated
from sattn_client.proto import predictor_pb2 as pb
from sattn_client.proto import predictor_pb2_grpc as pb_grpc

WINDOW = {"agents": [{"id": "a", "positions": [[0, 0], [0.4, 0]]}]}
REQ = pb.PredictRequest(agents=[pb.AgentWindow(id="a", positions=[pb.Observation(x=0, y=0)])])


def test_rest_wants_a_known_key_and_says_no_more(make_server):
    s = make_server(api_keys="k-one,k-two")
    for headers in ({}, {"Authorization": "Bearer nope"}, {"X-API-Key": "k-one-x"},
                    {"Authorization": "Basic k-one"}, {"Authorization": "Bearer"}):
        r = s.http.post("/v1/predict", json=WINDOW, headers=headers)
        assert r.status_code == 401, headers
        body = r.json()
        assert body["code"] == "UNAUTHENTICATED" and "k-one" not in r.text
        assert r.headers["www-authenticate"].startswith("Bearer")
    assert s.http.post("/v1/predict", json=WINDOW,
                       headers={"Authorization": "Bearer k-one"}).is_success
    assert s.http.post("/v1/predict", json=WINDOW, headers={"X-API-Key": "k-two"}).is_success
    assert s.http.post("/v1/sessions").status_code == 401
    # a repeated key header is judged by its first value, as every other header is read
    for first, then, ok in (("k-one", "nope", True), ("nope", "k-one", False)):
        r = s.http.post("/v1/predict", json=WINDOW,
                        headers=[("X-API-Key", first), ("X-API-Key", then)])
        assert r.is_success == ok, (first, then)
    for open_path in ("/livez", "/readyz", "/metrics"):  # probes and scrapers carry no key
        assert s.http.get(open_path).is_success


def test_health_can_be_closed_too_and_keys_come_from_a_file(make_server, tmp_path: Path):
    keys = tmp_path / "keys"
    keys.write_text("# robots\nfile-key  # the fleet\n\n")
    s = make_server(api_keys_file=keys, auth_health=True)
    assert s.http.get("/livez").status_code == 401
    assert s.http.get("/livez", headers={"X-API-Key": "file-key"}).is_success
    stub = health_pb2_grpc.HealthStub(s.channel)
    with pytest.raises(grpc.RpcError) as e:
        stub.Check(health_pb2.HealthCheckRequest(), timeout=10)
    assert e.value.code() == grpc.StatusCode.UNAUTHENTICATED


def test_grpc_wants_a_known_key_on_every_method(make_server):
    s = make_server(api_keys="g-key")
    with pytest.raises(grpc.RpcError) as e:
        s.grpc.Predict(REQ, timeout=10)
    assert e.value.code() == grpc.StatusCode.UNAUTHENTICATED
    with pytest.raises(grpc.RpcError) as e:
        s.grpc.Predict(REQ, timeout=10, metadata=(("authorization", "Bearer wrong"),))
    assert e.value.code() == grpc.StatusCode.UNAUTHENTICATED
    with pytest.raises(grpc.RpcError) as e:
        list(s.grpc.StreamFrames(iter([pb.Frame(t=0.0)]), timeout=10))
    assert e.value.code() == grpc.StatusCode.UNAUTHENTICATED
    assert s.grpc.Predict(REQ, timeout=10, metadata=(("authorization", "Bearer g-key"),))
    assert s.grpc.Predict(REQ, timeout=10, metadata=(("x-api-key", "g-key"),))
    ups = list(s.grpc.StreamFrames(iter([pb.Frame(t=0.0)]), timeout=10,
                                   metadata=(("x-api-key", "g-key"),)))
    assert len(ups) == 1 and not ups[0].error.code
    health = health_pb2_grpc.HealthStub(s.channel).Check(health_pb2.HealthCheckRequest(),
                                                           timeout=10)
    assert health.status == health_pb2.HealthCheckResponse.SERVING  # open by default


@pytest.mark.parametrize("scheme", ["http", "grpc"])
def test_the_sdk_sends_its_key(make_server, scheme):
    s = make_server(api_keys="sdk-key")
    url = s.url if scheme == "http" else f"grpc://{s.target}"
    with Client(url, api_key="sdk-key") as c:
        assert c.predict({"a": [[0, 0], [0.4, 0]]}).agent("a")
        with c.session() as sess:
            assert list(sess.stream([(0.0, [("a", 0.0, 0.0)])]))[0].steps == 1
    with Client(url, reconnect_s=5) as c, pytest.raises(Unauthenticated):
        c.predict({"a": [[0, 0]]})  # (not retried: it fails at once)


def self_signed(tmp: Path) -> tuple[Path, Path]:
    """A certificate for 127.0.0.1 and localhost, and its key (PEM files)."""
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "localhost")])
    now = datetime.datetime.now(datetime.UTC)
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=1))
            .add_extension(x509.SubjectAlternativeName([
                x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
                critical=False)
            .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
            .sign(key, hashes.SHA256()))
    cert_path, key_path = tmp / "cert.pem", tmp / "key.pem"
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    key_path.write_bytes(key.private_bytes(serialization.Encoding.PEM,
                                           serialization.PrivateFormat.PKCS8,
                                           serialization.NoEncryption()))
    return cert_path, key_path


def test_tls_on_both_apis_with_the_sdk(make_server, tmp_path: Path):
    cert, key = self_signed(tmp_path)
    s = make_server(tls_cert=cert, tls_key=key, api_keys="tls-key")
    port, gport = s.service.http_port, s.service.grpc_port
    r = httpx.get(f"https://127.0.0.1:{port}/livez",
                  verify=ssl.create_default_context(cafile=str(cert)))
    assert r.is_success
    with pytest.raises(httpx.HTTPError):  # no plain HTTP on the TLS port
        httpx.get(f"http://127.0.0.1:{port}/livez", timeout=5)
    for url in (f"https://127.0.0.1:{port}", f"grpcs://127.0.0.1:{gport}"):
        with Client(url, api_key="tls-key", ca=str(cert)) as c:
            assert c.predict({"a": [[0, 0], [0.4, 0]]}).agent("a")
    creds = grpc.ssl_channel_credentials(cert.read_bytes())
    with grpc.secure_channel(f"127.0.0.1:{gport}", creds) as ch:
        m = pb_grpc.PredictorStub(ch).Predict(REQ, timeout=10,
                                              metadata=(("x-api-key", "tls-key"),))
        assert len(m.agents) == 1


def test_half_a_tls_pair_is_refused(engine, tmp_path: Path):
    import asyncio

    from sattn.service.server import Service

    from .conftest import settings

    cert, _ = self_signed(tmp_path)
    with pytest.raises(ValueError, match="tls_cert and tls_key"):
        asyncio.run(Service(settings(tls_cert=cert), engine).start())


def test_the_container_health_check_asks_the_server_its_settings_describe(make_server,
                                                                         tmp_path: Path):
    from sattn.service.healthcheck import ready

    from .conftest import settings

    cert, key = self_signed(tmp_path)
    s = make_server(tls_cert=cert, tls_key=key, api_keys="hc-key", auth_health=True)
    given = {"http_port": s.service.http_port, "tls_cert": cert, "tls_key": key}
    assert ready(settings(**given, api_keys="hc-key", auth_health=True))
    assert not ready(settings(**given, auth_health=True))  # no key to give: 401
    assert not ready(settings(**{**given, "tls_cert": None, "tls_key": None},
                              api_keys="hc-key", auth_health=True))  # plain HTTP on TLS
    plain = make_server()
    assert ready(settings(http_port=plain.service.http_port))
    assert not ready(settings(http_port=plain.service.http_port, host="0.0.0.0",
                              tls_cert=cert, tls_key=key))  # TLS asked of a plain server
