#!/usr/bin/env bash
# The direction commands through the real programs: phantom direction recordings (000 §II),
# `nailforce atlas build`, `nailforce classify` (text, --json, --predictions, HDF5 and
# import directories, labels from labels.csv and from forces), `nailforce atlas sweep`,
# and the errors for bad input. Subjects 0-4 build the atlas; subject 5 is not in it.
set -euo pipefail
nf=$1 phantom=$2
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
cd "$tmp"

for i in 0 1 2 3 4 5; do
  "$phantom" -q -o train$i --subject $i --subject-seed 11 --seed $((700 + i)) --directions --recordings 4 --per-class 2
done
"$phantom" -q -o test5 --subject 5 --subject-seed 11 --seed 805 --directions --recordings 5 --per-class 1
"$phantom" -q -o test0 --subject 0 --subject-seed 11 --seed 800 --directions --recordings 5 --per-class 1

"$nf" atlas build -q train0 train1 train2 train3 train4 -o atlas.h5 --resolution 20 > build.txt
cat build.txt
grep -q "wrote atlas.h5: 240 images of 5 subjects, 20x20" build.txt

# Text report: Tables I-IV layout and the confusion matrix.
"$nf" classify -q atlas.h5 test5 > report.txt
cat report.txt
grep -q "| P05 | 30 |" report.txt
grep -q "Confusion (rows: true direction, columns: decided)" report.txt
grep -q "subject P05: not in the atlas, -fy/-fz layer: none" report.txt

# JSON: accuracy, per_class, per_subject, confusion; a subject in the atlas gets its own layer.
"$nf" classify -q atlas.h5 test5 test0 --json --predictions pred.csv > c.json
python3 - c.json <<'PY'
import json, sys
j = json.load(open(sys.argv[1]))
assert j["n"] == 60, j["n"]
assert set(j["per_class"]) == {"+fx", "-fx", "+fy", "-fy", "-fz", "zero"}, j["per_class"]
assert all(v["n"] == 10 for v in j["per_class"].values()), j["per_class"]
assert len(j["confusion"]["counts"]) == 6 and all(len(r) == 6 for r in j["confusion"]["counts"])
assert sum(map(sum, j["confusion"]["counts"])) == 60
assert j["subjects"]["P00"]["in_atlas"] and j["subjects"]["P00"]["layer2"] == "subject", j["subjects"]
assert not j["subjects"]["P05"]["in_atlas"] and j["subjects"]["P05"]["layer2"] == "none", j["subjects"]
# Five subjects in the atlas (the docs' 15 do far better); chance is 1/6.
assert j["accuracy"] >= 0.6, j["accuracy"]
assert j["press_vs_no_press"]["accuracy"] >= 0.95, j["press_vs_no_press"]
print("classify: accuracy %.3f, press vs no press %.3f over %d frames" % (j["accuracy"], j["press_vs_no_press"]["accuracy"], j["n"]))
PY
test "$(head -1 pred.csv)" = "session,frame,subject,truth,decided,p+fx,p-fx,p+fy,p-fy,p-fz,pzero"
test "$(wc -l < pred.csv)" -eq 61

# The HDF5 session gives the same result as its import directory.
"$nf" import -q test5 -o test5.h5 > /dev/null
"$nf" classify -q atlas.h5 test5 --json > dir.json
"$nf" classify -q atlas.h5 test5 --json --hierarchical auto | grep -q '"layer2":"common"'
"$nf" classify -q atlas.h5 test0 --json --hierarchical off | grep -q '"layer2":"none"' 
"$nf" classify -q atlas.h5 test5.h5 --json > h5.json
python3 -c "import json,sys; a,b=(json.load(open(f)) for f in sys.argv[1:]); assert a['confusion']==b['confusion'], (a,b)" dir.json h5.json

# Without labels.csv the labels come from the forces (000's thresholds) and agree with it.
cp -r test5 nolabels && rm nolabels/labels.csv
"$nf" classify -q atlas.h5 nolabels --json > nolabels.json
python3 -c "
import json, sys
a, b = json.load(open('dir.json')), json.load(open('nolabels.json'))
assert b['n'] >= 0.9 * a['n'], (a['n'], b['n'])
assert abs(a['accuracy'] - b['accuracy']) < 0.1, (a['accuracy'], b['accuracy'])
"

# --min-accuracy turns a shortfall into exit code 3.
set +e
"$nf" classify -q atlas.h5 test5 --min-accuracy 1 > /dev/null 2> min.err
rc=$?
set -e
if [ "$(python3 -c "import json; print(json.load(open('dir.json'))['accuracy'] < 1)")" = True ]; then
  test "$rc" -eq 3
  grep -q "below --min-accuracy" min.err
fi

# Resolution sweep (000 Fig. 22): a PNG and a CSV.
"$nf" atlas sweep -q --train train0 train1 train2 --test test5 --resolutions 4,8,16 -o sweep > sweep.txt
head -c 8 sweep/resolution_sweep.png | od -An -c | grep -q "P   N   G"
test "$(wc -l < sweep/resolution_sweep.csv)" -eq 4

# Bad input: exit 1 with the file and the reason.
expect_fail() {
  local want=$1
  shift
  set +e
  "$@" > out.txt 2> err.txt
  local rc=$?
  set -e
  if [ "$rc" -ne 1 ] || ! grep -q -- "$want" err.txt; then
    echo "expected exit 1 and '$want' from: $*"
    echo "got rc=$rc:"
    cat err.txt
    exit 1
  fi
}
expect_fail "not a direction atlas" "$nf" classify -q test5.h5 test5
echo "not HDF5" > fake.h5
expect_fail "fake.h5: not an HDF5 file" "$nf" classify -q fake.h5 test5
expect_fail "no such file" "$nf" classify -q missing.h5 test5
mkdir empty
expect_fail "empty" "$nf" atlas build -q empty -o bad.h5
expect_fail "reference" "$nf" classify -q atlas.h5 test5 --reference 9999
cp -r train1 nozero && grep -v ",zero$" train1/labels.csv > nozero/labels.csv
expect_fail "subject P01: class zero has 0 registered frames" "$nf" atlas build -q nozero -o nozero.h5 --resolution 10
expect_fail "expected raw, ratio or difference" "$nf" atlas build -q train1 -o x.h5 --features colour

# Issue 18: a session with no usable finger (every frame dark) is left out, named, and
# the atlas is built from the others; per-path registration counts are reported. Only
# unusable sessions: the build fails, saying why.
cp -r train2 blank
python3 - blank/frames <<'PY'
import os, struct, sys, zlib
d = sys.argv[1]
def png(w, h):
    raw = b"".join(b"\0" + bytes([12, 12, 12]) * w for _ in range(h))
    chunk = lambda t, data: struct.pack(">I", len(data)) + t + data + struct.pack(">I", zlib.crc32(t + data) & 0xffffffff)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)) + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b"")
for f in os.listdir(d):
    if f.endswith(".png"):
        open(os.path.join(d, f), "wb").write(png(320, 240))
PY
sed -i 's/,P02,/,PX2,/' blank/labels.csv
"$nf" atlas build -q train0 blank train1 -o skip.h5 --resolution 10 > skip.txt 2> skip.err
cat skip.txt skip.err
grep -q "wrote skip.h5: .* of 2 subjects" skip.txt
grep -q "warning: left out: blank: no usable reference frame" skip.err
grep -q "registration paths: corners" skip.txt
grep -q "subject P00: registered 100.0%" skip.txt
"$nf" atlas build -q train0 train1 -o skip2.h5 --resolution 10 --json > build.json
python3 - build.json <<'PY'
import json, sys
j = json.load(open(sys.argv[1]))
r = j["registration"]
assert r["registered"] == r["corners"] + r["intensity"] + r["contour"] == 96, r
s = j["sessions"][0]["registration"]
assert s["registered_share"] == 1.0 and s["nail"] == "edges", s
PY
"$nf" classify -q atlas.h5 test5 blank --json > skipc.json 2> skipc.err
python3 -c "
import json; j = json.load(open('skipc.json'))
assert j['left_out'][0]['path'] == 'blank', j['left_out']
assert j['registration']['corners'] + j['registration']['intensity'] + j['registration']['contour'] == j['n'], j['registration']
assert j['subjects']['P05']['registration']['registered_share'] == 1.0
"
expect_fail "no usable subject among 1 sessions" "$nf" atlas build -q blank -o blank.h5 --resolution 10
echo "direction CLI OK"
