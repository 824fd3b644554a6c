#!/usr/bin/env bash
# End to end through the real programs: phantom calibration (cone grid, ~1000 hold-end
# frames, 002 §2) and held-out validation (200 random points in the cone) for one subject,
# import, fit, validate, predict, report. Asserts the published 002 accuracy (shear RMS
# <= 0.3 N, normal RMS <= 0.5 N) for the default method and prints the literal method's.
set -euo pipefail
nf=$1 phantom=$2
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

"$phantom" -q -o "$tmp/calib" --subject 7 --seed 7001 --trajectory cartesian --points 1000
"$phantom" -q -o "$tmp/valid" --subject 7 --seed 7002 --trajectory random --points 200

"$nf" import -q "$tmp/calib" -o "$tmp/calib.h5"
test -s "$tmp/calib.h5"
"$nf" fit -q "$tmp/calib.h5" -o "$tmp/model.h5"
"$nf" validate -q "$tmp/model.h5" "$tmp/valid" --json > "$tmp/v.json"
cat "$tmp/v.json"
python3 - "$tmp/v.json" <<'PY'
import json, sys
v = json.load(open(sys.argv[1]))
assert v["n"] == 200, v
assert v["rms_fx"] <= 0.3 and v["rms_fy"] <= 0.3, ("shear RMS above 0.3 N", v)
assert v["rms_fz"] <= 0.5, ("normal RMS above 0.5 N", v)
print("default method: rms fx %.3f fy %.3f fz %.3f N over %d frames" % (v["rms_fx"], v["rms_fy"], v["rms_fz"], v["n"]))
PY

# --max-rms limits turn into exit code 3.
set +e
"$nf" validate -q "$tmp/model.h5" "$tmp/valid" --max-rms-shear 0.001 > /dev/null
rc=$?
set -e
test "$rc" -eq 3

# validate --live (issue 17): without a lag model the live path is the offline one, and a
# hold-end session has no effective delay; a lag model on a 30 fps stream has a delay per
# axis, offline and live, and its live (causal) figures differ from the smoother's.
"$nf" validate -q --live "$tmp/model.h5" "$tmp/valid" --json > "$tmp/vl.json"
"$phantom" -q -o "$tmp/stream" --subject 7 --seed 7003 --trajectory random --points 12 --frames all
"$nf" fit -q "$tmp/calib.h5" -o "$tmp/lag.h5" --method lag > /dev/null
"$nf" validate -q --live "$tmp/lag.h5" "$tmp/stream" --json --predictions "$tmp/live.csv" > "$tmp/sl.json"
python3 - "$tmp/vl.json" "$tmp/sl.json" "$tmp/live.csv" <<'PY'
import csv, json, sys
h, s = json.load(open(sys.argv[1])), json.load(open(sys.argv[2]))
rows = list(csv.DictReader(open(sys.argv[3])))
for k in ("rms_fx", "rms_fy", "rms_fz", "within_1sigma", "n"):
    assert h["live"][k] == h[k], (k, h)
for v in (h, h["live"]):
    assert v["stream"] is False and v["delay_reference"] is None, v
    assert [v["delay_ms_f" + a] for a in "xyz"] == [None] * 3, v
assert s["lag_compensated"] and s["live"]["lag_compensated"], s
for v in (s, s["live"]):
    assert v["stream"] is True and v["delay_reference"] == "force_history", v
    assert all(-500 < v["delay_ms_f" + a] < 1000 for a in "xyz"), v
    assert len(v["within_1sigma"]) == 3, v
assert any(abs(s["live"]["rms_f" + a] - s["rms_f" + a]) > 1e-3 for a in "xyz"), s
assert len(rows) == s["live"]["n"], (len(rows), s["live"]["n"])
print("stream, lag model: offline rms %.3f/%.3f/%.3f delay %.0f/%.0f/%.0f ms; live rms %.3f/%.3f/%.3f delay %.0f/%.0f/%.0f ms"
      % tuple([s[k] for k in ("rms_fx", "rms_fy", "rms_fz", "delay_ms_fx", "delay_ms_fy", "delay_ms_fz")] +
              [s["live"][k] for k in ("rms_fx", "rms_fy", "rms_fz", "delay_ms_fx", "delay_ms_fy", "delay_ms_fz")]))
PY

# The literal 002 method, for the record (docs/accuracy.md explains the difference).
"$nf" fit -q "$tmp/calib.h5" -o "$tmp/model002.h5" --method 002
"$nf" validate -q "$tmp/model002.h5" "$tmp/valid"

# predict: one row per frame, with header, prediction and measured force.
"$nf" predict -q "$tmp/model.h5" "$tmp/valid" -o "$tmp/p.csv"
test "$(head -1 "$tmp/p.csv")" = "frame,t_ns,fx,fy,fz,sd_fx,sd_fy,sd_fz,quality,measured_fx,measured_fy,measured_fz"
test "$(wc -l < "$tmp/p.csv")" -eq 201

# report: the plots and tables exist and the PNGs are real images.
"$nf" report -q "$tmp/model.h5" "$tmp/valid" -o "$tmp/report" > /dev/null
for f in index.html report.md rms.json fx.png fy.png fz.png scatter.png; do test -s "$tmp/report/$f"; done
head -c 8 "$tmp/report/fx.png" | od -An -c | grep -q "P   N   G"

# report with the resolution study (issue 3): the calibration session refitted at 5x5 and
# 20x20 with the model's method; the 20x20 refit is the model itself, so its RMS must be
# the validation's, and 5x5 must be worse on every axis.
"$nf" report -q "$tmp/model.h5" "$tmp/valid" -o "$tmp/report2" --resolution-study "$tmp/calib.h5" \
  --resolutions 20,5 > /dev/null
for f in resolution.json resolution.png; do test -s "$tmp/report2/$f"; done
grep -q "## Resolution study" "$tmp/report2/report.md"
python3 - "$tmp/report2/resolution.json" "$tmp/v.json" <<'PY'
import json, sys
st, v = json.load(open(sys.argv[1])), json.load(open(sys.argv[2]))
assert [p["size"] for p in st["points"]] == [5, 20], st
p5, p20 = st["points"]
for a in ("fx", "fy", "fz"):
    assert abs(p20["rms_" + a] - v["rms_" + a]) < 1e-9, (a, p20, v)
    assert p5["rms_" + a] > p20["rms_" + a], (a, p5, p20)
print("resolution study: 5x5 rms %.3f/%.3f/%.3f, 20x20 %.3f/%.3f/%.3f N" % tuple(
    [p5["rms_" + a] for a in ("fx", "fy", "fz")] + [p20["rms_" + a] for a in ("fx", "fy", "fz")]))
PY
set +e
err=$("$nf" report -q "$tmp/model.h5" "$tmp/valid" -o "$tmp/report3" --resolution-study "$tmp/calib.h5" \
  --resolutions 5,x 2>&1)
rc=$?
set -e
test "$rc" -eq 1
echo "$err" | grep -q "'x' in '5,x': expected sizes N"
test ! -e "$tmp/report3"
echo "end-to-end OK"
