#!/usr/bin/env bash
# Interop check of ROS 2 bags (MCAP + CDR), called by tests/interop/run:
#   1. the synthetic office (change run 1, small images, few frames) exported as a TUM sequence
#      is written as a ROS 2 bag by the reference Python writer (mcap-ros2-support; bgr8 colour,
#      16UC1 depth, camera infos, tf map -> odom -> base_link -> camera_link ->
#      camera_color_optical_frame), raw and compressed (JPEG + compressedDepth PNG);
#   2. each bag replayed through `vigil-sensor --source ros2:...` (into export-tum) gives the
#      direct source's frames: same stamps, poses, depth (exact), colour (exact raw, close for
#      JPEG) and keyframes (tests/interop/ros2_bag.py compare);
#   3. a bag with a TF gap: the frames in the gap are skipped and counted (missing_tf), the
#      others are the direct source's;
#   4. a bag whose chunks are lz4 (this build reads zstd and uncompressed) is refused with a
#      message that says so;
#   5. the reverse: `vigil-sensor export-ros2` decodes with mcap-ros2-support's reader (every
#      topic, TF chain = poses, depth = direct depth), and replays to the direct frames.
# Usage: ros2_interop.sh PYTHON BIN_DIR
set -euo pipefail
py=$1
bin=$2
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
frames=24
check=tests/interop/ros2_bag.py

"$bin/vigil-sensor" export-tum --source world:office:change1 --frames "$frames" --width 160 --height 120 \
  --out "$work/direct" 2>/dev/null

# replay BAG OUT [vigil-sensor options...]: the bag's frames as a TUM sequence; the source's
# end-of-bag summary (counters) is left in OUT.log.
replay() {
  local bag=$1 out=$2
  shift 2
  RUST_LOG=info "$bin/vigil-sensor" export-tum --source "ros2:$bag" --frames 100000 --out "$out" "$@" \
    >/dev/null 2>"$out.log" || { cat "$out.log" >&2; echo "ros2 interop: FAIL: replaying $bag" >&2; return 1; }
  grep -o 'ROS 2 bag finished.*' "$out.log" | sed 's/^/  /' || true
}

for variant in raw compressed; do
  flag=()
  tol=0
  if [[ $variant == compressed ]]; then flag=(--compressed); tol=3; fi
  echo "ros2 interop: $variant bag from mcap-ros2-support, replayed through --source ros2:"
  "$py" "$check" write "$work/direct" "$work/$variant.mcap" "${flag[@]}"
  replay "$work/$variant.mcap" "$work/$variant"
  "$py" "$check" compare "$work/direct" "$work/$variant" --colour-tol "$tol"
done

echo "ros2 interop: a bag with a TF gap (frames 8..10 without odom -> base_link)"
"$py" "$check" write "$work/direct" "$work/gap.mcap" --tf-gap 8:11
replay "$work/gap.mcap" "$work/gap" --ros2-max-tf-gap 0.05
if ! grep -q 'missing_tf=3 ' "$work/gap.log"; then
  echo "ros2 interop: FAIL: the TF gap is not counted as 3 frames without TF:" >&2
  cat "$work/gap.log" >&2
  exit 1
fi
"$py" "$check" compare "$work/direct" "$work/gap" --skipped 8:11

echo "ros2 interop: an lz4-compressed bag is refused with a clear message"
"$py" "$check" write "$work/direct" "$work/lz4.mcap" --lz4 >/dev/null
if "$bin/vigil-sensor" export-tum --source "ros2:$work/lz4.mcap" --frames 1 --out "$work/lz4" 2>"$work/lz4.log"; then
  echo "ros2 interop: FAIL: an lz4 bag was read" >&2
  exit 1
fi
grep -q 'chunks are compressed with lz4, which this build cannot read' "$work/lz4.log" ||
  { cat "$work/lz4.log" >&2; echo "ros2 interop: FAIL: the lz4 refusal does not say why" >&2; exit 1; }
grep -o 'chunks are compressed.*' "$work/lz4.log" | sed 's/^/  /'

echo "ros2 interop: vigil-sensor export-ros2 read by mcap-ros2-support, and replayed"
"$bin/vigil-sensor" export-ros2 --source "tum:$work/direct" --frames "$frames" --out "$work/ours.mcap" 2>/dev/null
"$py" "$check" read "$work/ours.mcap" "$work/direct"
replay "$work/ours.mcap" "$work/ours"
"$py" "$check" compare "$work/direct" "$work/ours"
echo "ros2 interop: OK"
