#!/usr/bin/env bash
# Do runs made by an older revision still load and render the same? Builds REV (a commit, tag or
# branch) in a git worktree under target/compare-REV, makes a tiny capture, teacher and student with
# it, then relights and evaluates them with REV's binary and with this checkout's, and compares:
# the relit EXRs byte for byte, the evaluations' metrics.json and env/metrics.json value for value.
#
#   scripts/compare-with-rev.sh 0ef0a26        (about 15 minutes on 2 cores, mostly REV's build)
set -euo pipefail
rev="${1:?usage: scripts/compare-with-rev.sh REV}"
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/setup-torch.sh"
(cd "$root" && cargo build --release --quiet -p rhands)
new="$root/target/release/rhands"
tree="$root/target/compare-$rev"
if [ ! -d "$tree" ]; then
  git -C "$root" worktree add --detach "$tree" "$rev"
fi
mkdir -p "$tree/.cargo"
cp "$root/.cargo/config.toml" "$tree/.cargo/config.toml"
(cd "$tree" && cargo build --release --quiet -p rhands)
old="$tree/target/release/rhands"
maps="$root/assets/envmaps"
w="$(mktemp -d)"
trap 'rm -rf "$w"' EXIT

"$old" --quiet stage capture --preset tiny --out "$w/cap" --sequences right,both --poses 2
"$old" --quiet train teacher --capture "$w/cap" --out "$w/teacher" --preset tiny --steps 30
"$old" --quiet train student --teacher "$w/teacher" --envmaps "$maps" --out "$w/student" --preset tiny --steps 20
for which in old new; do
  bin="$old"
  [ "$which" = new ] && bin="$new"
  "$bin" --quiet relight --run "$w/student" --env "$maps/dawn.hdr" --rotate 40 --hand both --out "$w/$which-student.exr"
  "$bin" --quiet relight --run "$w/teacher" --env "$maps/dawn.hdr" --rotate 40 --hand right --out "$w/$which-teacher.exr"
  "$bin" --quiet eval --run "$w/teacher" --run "$w/student" --capture "$w/cap" --envmaps "$maps" \
    --out "$w/$which-eval" --env-draws 1 --env-cameras 1 >/dev/null
done
status=0
for m in student teacher; do
  if cmp -s "$w/old-$m.exr" "$w/new-$m.exr"; then
    echo "relight $m: identical bytes"
  else
    echo "relight $m: differs: $("$new" metrics "$w/old-$m.exr" "$w/new-$m.exr")"
    status=1
  fi
done
python3 - "$w" <<'PY' || status=1
import json, sys
w = sys.argv[1]
same = True
for f in ["metrics.json", "env/metrics.json"]:
    a = json.load(open(f"{w}/old-eval/{f}"))["methods"]
    b = json.load(open(f"{w}/new-eval/{f}"))["methods"]
    for m in a:
        for s in a[m]:
            x, y = a[m][s], b[m][s]
            ok = (x["mse_e3"], x["ssim"]) == (y["mse_e3"], y["ssim"])
            same &= ok
            print(f"eval {f} {m} {s}: mse {x['mse_e3']:.6g} / {y['mse_e3']:.6g}, ssim {x['ssim']:.6g} / {y['ssim']:.6g}"
                  + ("" if ok else "  DIFFERS"))
sys.exit(0 if same else 1)
PY
exit $status
