# The project's commands. CI runs `./run test` (through .ci/run); `make test` is the same.
PY ?= python

.PHONY: setup test lint typecheck unit evaluate levels bench serve proto

setup:  # the venv, torch (CPU), the project and what the tests drive (./run does this itself)
	scripts/bootstrap.sh test

test:  # lint, type checks and the tests: the Quickstart's `./run test`
	./run test

lint:
	ruff check .

typecheck:
	$(PY) scripts/typecheck.py

unit:
	$(PY) -m pytest

evaluate:  # the scores RESULTS.md and results/*.md are written from (per fold: results/NAME-FOLD.json)
	sattn evaluate --fold all --arch social-attention social-lstm lstm --protocol sgan --samples 20 --json results/modes_sgan.json
	sattn evaluate --fold all --arch social-attention social-lstm lstm --protocol paper --samples 20 --json results/modes_paper.json
	sattn evaluate --fold all --model model/checkpoints/all.pt --protocol sgan --samples 20 --json results/served_sgan.json
	scripts/evaluate_anchors.sh eth hotel univ zara1 zara2
	BASE=relax scripts/evaluate_anchors.sh eth hotel univ zara1 zara2
	scripts/evaluate_rollout.sh eth hotel univ zara1 zara2
	sattn evaluate --fold all --head rollout --protocol sgan --samples 20 --bf16 --json results/sgan.json
	sattn evaluate --fold all --head rollout --protocol sgan --samples 0 --json results/sgan_fp32.json
	sattn evaluate --fold all --head rollout --protocol paper --samples 20 --bf16 --json results/paper.json
	$(PY) scripts/write_results.py

levels:  # the modes-head checkpoints' conformal factors (`levels`), and the shares they hold
	$(PY) scripts/fit_levels.py
	sattn evaluate --fold all --protocol sgan --samples 0 --json results/levels_sgan.json
	$(PY) scripts/write_results.py

bench:  # the speed and load numbers of RESULTS.md, results/speed.md and results/serving.md
	sattn bench model --json results/bench.json > results/bench.md
	$(PY) scripts/plot_bench.py
	$(PY) scripts/profile_window.py > results/bf16_profile.md
	sattn bench load --json results/load.json > results/load.md
	$(PY) scripts/bench_ros.py  # sattn replay of a 10-minute bag of 20 people (docs/ros.md)
	$(PY) scripts/write_results.py

serve:  # REST on :8000, gRPC on :50051, the shipped all-scenes model (settings: SATTN_*)
	./run serve

proto:  # regenerate the committed gRPC code after editing proto/
	$(PY) scripts/gen_proto.py
