#!/usr/bin/env bash
# Runs every fuzz target for SECS seconds each (default 60) under a memory cap: libFuzzer
# reports as a crash any single allocation over 512 MB (no input here backs one) and any
# process over 2 GB resident. Seeds each corpus from the repository's own files first.
# Needs cargo-fuzz (`cargo install cargo-fuzz`) and a nightly toolchain, or stable with
# RUSTC_BOOTSTRAP=1 (set here). Findings land in fuzz/artifacts/<target>/; each one fixed
# is kept as a regression test in tests/suite/fuzz_found.rs.
#
#   bash fuzz/run.sh            # all targets, 60 s each
#   SECS=600 bash fuzz/run.sh episodes checkpoint
set -euo pipefail
cd "$(dirname "$0")"
secs=${SECS:-60}
targets=("$@")
if [ ${#targets[@]} -eq 0 ]; then
  targets=(spec dataset episodes checkpoint row_file log)
fi
export RUSTC_BOOTSTRAP=1
seed() {  # seed TARGET NAME < bytes
  mkdir -p "corpus/$1"
  cat > "corpus/$1/seed-$2"
}
fixture=../tests/fixtures/lerobot
for f in ../constraints/*.toml; do seed spec "$(basename "$f")" < "$f"; done
head -40 ../constraints/data/small.csv | seed dataset csv
{ printf '\x00'; printf 'episode_index,frame_index,x,u\n0,0,0.1,0.5\n0,1,0.2,0.4\n0,2,0.3,0.1\n1,0,0.0,0.2\n1,1,0.1,0.3\n'; } | seed episodes csv
{ printf '\x03'; cat "$fixture/data/chunk-000/episode_000000.parquet"; } | seed episodes parquet
{ printf '\x04'; cat "$fixture/meta/info.json"; } | seed episodes info
{ printf '\x05'; cat "$fixture/data/chunk-000/episode_000001.parquet"; } | seed episodes chunk
python3 - <<'PY'
import io, json, struct, zipfile
def npy(shape, values):
    head = "{'descr': '<f4', 'fortran_order': False, 'shape': %s, }" % (shape,)
    head += " " * (63 - (10 + len(head)) % 64) + "\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(head)) + head.encode() + struct.pack("<%df" % len(values), *values)
def safetensors(tensors, meta):
    header, data = {"__metadata__": meta}, b""
    for name, (shape, values) in tensors.items():
        raw = struct.pack("<%df" % len(values), *values)
        header[name] = {"dtype": "F32", "shape": shape, "data_offsets": [len(data), len(data) + len(raw)]}
        data += raw
    h = json.dumps(header).encode()
    return struct.pack("<Q", len(h)) + h + data
x = npy("(4,)", [0.1, 0.2, 0.3, 0.4])
open("corpus/episodes/seed-npy", "wb").write(b"\x02" + x)
buf = io.BytesIO()
with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as z:
    for name in ["episode_index", "frame_index", "x", "u"]:
        z.writestr(name + ".npy", x)
open("corpus/episodes/seed-npz", "wb").write(b"\x01" + buf.getvalue())
rows = {"state": ([3, 2], [0.0] * 6), "action": ([3, 1], [0.0] * 3), "target": ([3, 2], [0.0] * 6)}
import os
for t in ["row_file", "dataset", "checkpoint"]:
    os.makedirs("corpus/" + t, exist_ok=True)
open("corpus/row_file/seed-rows", "wb").write(safetensors(rows, {"state": "s0,s1"}))
open("corpus/dataset/seed-st", "wb").write(safetensors(rows, {}))
open("corpus/checkpoint/seed-weights", "wb").write(safetensors({"net.l0.weight": ([2, 3], [0.0] * 6)}, {"format": "suffice-checkpoint", "version": "3"}))
os.makedirs("corpus/log", exist_ok=True)
open("corpus/log/seed-log", "w").write("step,objective,lagrangian,c,lambda_c\n1,0.6,0.6,0.02,0\n7,0.5,0.5,0.01,0.1\n")
PY
for t in "${targets[@]}"; do
  echo "== $t: ${secs} s"
  cargo fuzz run "$t" "corpus/$t" -- -max_total_time="$secs" -malloc_limit_mb=512 \
    -rss_limit_mb=2048 -timeout=10 -print_final_stats=1 2>&1 \
    | grep -E "stat::number_of_executed_units|stat::peak_rss_mb|cov:.*(DONE|INITED)|ERROR|SUMMARY|Test unit written" || true
done
