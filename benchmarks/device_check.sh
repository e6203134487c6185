#!/usr/bin/env bash
# The accelerator check: sampling, a whole textured chair and training throughput at the paper's sizes, in
# under 9 minutes on one GPU. Writes one JSON per benchmark into OUT (default: ./device_check) and prints
# them; each step has its own time limit, so that one slow step cannot take the others' time.
#
#     benchmarks/device_check.sh [OUT]        # PYTHON=... to use another interpreter (default .venv/bin/python)
#
# Numbers go into docs/benchmarks.md with the card's name (the JSON records `device`).
set -u
OUT=${1:-device_check}
PY=${PYTHON:-.venv/bin/python}
mkdir -p "$OUT"
here=$(cd "$(dirname "$0")" && pwd)
status=0

step() {  # step NAME SECONDS COMMAND...: run one benchmark with a time limit, keep going on failure
    local name=$1 limit=$2
    shift 2
    local start=$SECONDS
    echo "== $name (limit ${limit}s)" >&2
    if ! timeout "$limit" "$@" > "$OUT/$name.log" 2>&1; then
        echo "!! $name failed or ran out of time (see $OUT/$name.log)" >&2
        status=1
    fi
    echo "   $name: $((SECONDS - start)) s" >&2
}

"$PY" -c "import jax; print(jax.devices())" >&2
step sampling 150 "$PY" "$here/sampling.py" --presets rosinality-top tmnet-top tmnet-bottom --batches 1 8 64 \
    --methods cached reference --reference-heights 2 --repeats 2 --json "$OUT/sampling.json"
step sampling_bf16 90 "$PY" "$here/sampling.py" --presets rosinality-top tmnet-top tmnet-bottom --batches 1 64 \
    --methods cached --dtype bfloat16 --repeats 2 --json "$OUT/sampling_bf16.json"
step generate 120 "$PY" "$here/generate.py" --sizes paper tiny --repeats 2 --json "$OUT/generate.json"
step generate_bf16 60 "$PY" "$here/generate.py" --sizes paper --repeats 2 --no-split --dtype bfloat16 --json "$OUT/generate_bf16.json"
step train 120 "$PY" "$here/train_throughput.py" --configs chair --batch-per-device 16 --steps 2 --rounds 2 \
    --json "$OUT/train.json"
for f in "$OUT"/*.json; do echo "== $f"; cat "$f"; echo; done
exit $status
