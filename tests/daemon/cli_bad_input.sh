#!/usr/bin/env bash
# The CLI's contract for bad input: exit 1 with a message naming the file and the problem;
# exit 2 for usage errors; nothing half-written.
set -uo pipefail
nf=$1
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
fail=0
expect() {  # expect CODE PATTERN -- command...
  local code=$1 pattern=$2; shift 3
  local out rc
  out=$("$@" 2>&1); rc=$?
  if [ "$rc" -ne "$code" ] || ! grep -qF -- "$pattern" <<<"$out"; then
    echo "FAIL: $* -> rc $rc (want $code), output: $out (want '$pattern')"; fail=1
  fi
}
expect 2 "required" -- "$nf" fit
expect 2 "" -- "$nf" frobnicate
expect 0 "import" -- "$nf" --help
expect 1 "no such file or directory" -- "$nf" import "$tmp/none" -o "$tmp/x.h5"
mkdir -p "$tmp/d/frames"
echo '{"subject":"X"}' > "$tmp/d/meta.json"
printf 'frame,t_ns\n0,100\n' > "$tmp/d/frames.csv"
printf 't_ns,fx,fy,fz,tx,ty,tz\n0,0,0,0,0,0,0\n' > "$tmp/d/forces.csv"
expect 1 "frames/000000.png: missing (frames.csv line 2" -- "$nf" import "$tmp/d" -o "$tmp/x.h5"
printf 'not a png' > "$tmp/d/frames/000000.png"
expect 1 "000000.png: cannot be decoded" -- "$nf" import "$tmp/d" -o "$tmp/x.h5"
test ! -e "$tmp/x.h5" || { echo "FAIL: half-written session left behind"; fail=1; }
ls "$tmp" | grep -q tmp- && { echo "FAIL: temporary file left behind"; fail=1; }
# A frame outside the forces' time span: no force coverage, named with its time.
cp "$tmp/d/frames/000000.png" "$tmp/d/frames/000001.png" 2>/dev/null
printf 'frame,t_ns\n0,1000000\n1,9000000000\n' > "$tmp/d/frames.csv"
python3 -c "
import struct, zlib
def png(w, h):
    raw = b''.join(b'\\x00' + bytes([40] * (w * 3)) for _ in range(h))
    def chunk(t, d): return struct.pack('>I', len(d)) + t + d + struct.pack('>I', zlib.crc32(t + d) & 0xffffffff)
    return b'\\x89PNG\\r\\n\\x1a\\n' + chunk(b'IHDR', struct.pack('>IIBBBBB', w, h, 8, 2, 0, 0, 0)) + chunk(b'IDAT', zlib.compress(raw)) + chunk(b'IEND', b'')
for i in (0, 1): open('$tmp/d/frames/%06d.png' % i, 'wb').write(png(8, 6))
"
{ echo 't_ns,fx,fy,fz,tx,ty,tz'; for t in $(seq 0 2000000 20000000); do echo "$t,0,0,1,0,0,0"; done; } > "$tmp/d/forces.csv"
expect 1 "frame 1 (t_ns 9000000000) has no force coverage" -- "$nf" import "$tmp/d" -o "$tmp/x.h5"
expect 0 "1 frames without force coverage" -- "$nf" import "$tmp/d" -o "$tmp/x.h5" --allow-uncovered
test -s "$tmp/x.h5" || { echo "FAIL: --allow-uncovered wrote nothing"; fail=1; }
expect 1 "--resolution '20by20'" -- "$nf" fit "$tmp/d" -o "$tmp/m.h5" --resolution 20by20
expect 1 "method 'magic'" -- "$nf" fit "$tmp/d" -o "$tmp/m.h5" --method magic
expect 1 "not an HDF5 file" -- "$nf" validate "$tmp/d/frames.csv" "$tmp/d"

# Issue 15 item 7: forces beyond a sensor's range, and non-finite ones, are refused naming
# the file, line and column; --max-force raises the limit.
cp -r "$tmp/d" "$tmp/f"
bad_force() { { echo 't_ns,fx,fy,fz,tx,ty,tz'; echo "0,0,0,1,0,0,0"; echo "$1"; \
  for t in $(seq 4000000 2000000 20000000); do echo "$t,0,0,1,0,0,0"; done; } > "$tmp/f/forces.csv"; }
bad_force "2000000,0,0,1e300,0,0,0"
expect 1 "forces.csv:3: column 'fz': value '1e300' is outside the force sensor's range (|fz| <= 1000 N" -- \
  "$nf" import "$tmp/f" -o "$tmp/f.h5" --allow-uncovered
expect 0 "wrote" -- "$nf" import "$tmp/f" -o "$tmp/f.h5" --allow-uncovered --max-force 1e301
expect 1 "forces.csv:3: column 'fz': value '1e300' is outside" -- "$nf" fit "$tmp/f" -o "$tmp/fm.h5"
expect 1 "f.h5: /forces/wrench row 1: fz = 1e+300 N at t_ns 2000000 is outside" -- \
  "$nf" import "$tmp/f.h5" -o "$tmp/f2.h5" --allow-uncovered
bad_force "2000000,-1200,0,1,0,0,0"
expect 1 "forces.csv:3: column 'fx': value '-1200' is outside" -- "$nf" import "$tmp/f" -o "$tmp/f.h5" --allow-uncovered
for v in nan inf -inf; do
  bad_force "2000000,0,$v,1,0,0,0"
  expect 1 "forces.csv:3: column 'fy': value '$v' is not a finite number" -- \
    "$nf" import "$tmp/f" -o "$tmp/f.h5" --allow-uncovered
done
# Item 8: frames must be lossless: a JPEG named .png is refused, naming the frame.
cp -r "$tmp/d" "$tmp/j"
printf '\xff\xd8\xff\xe0\x00\x10JFIF\x00' > "$tmp/j/frames/000000.png"
expect 1 "frames/000000.png: is a JPEG image, not a PNG: frames must be lossless" -- \
  "$nf" import "$tmp/j" -o "$tmp/j.h5" --allow-uncovered
# Item 9: libhdf5 prints nothing of its own (a damaged frame read by a registration worker),
# and a recording a killed writer left open is read, or named with h5clear.
py=/usr/bin/python3
if "$py" -c "import h5py" 2>/dev/null; then
  cp "$tmp/x.h5" "$tmp/dmg.h5"
  "$py" - "$tmp/dmg.h5" <<'PY'
import sys, h5py
with h5py.File(sys.argv[1], "r") as f:
    c = f["frames/images"].id.get_chunk_info(0)
with open(sys.argv[1], "r+b") as out:
    out.seek(c.byte_offset); out.write(b"\xab" * c.size)
PY
  out=$("$nf" fit "$tmp/dmg.h5" -o "$tmp/dm.h5" --threads 2 2>&1)
  grep -q "HDF5-DIAG" <<<"$out" && { echo "FAIL: libhdf5's own error stack printed: ${out:0:300}"; fail=1; }
  grep -qF "dmg.h5:/frames/images: cannot read rows 0..1" <<<"$out" || { echo "FAIL: damaged frame: $out"; fail=1; }
  cp "$tmp/x.h5" "$tmp/swmr.h5" && cp "$tmp/x.h5" "$tmp/open.h5"
  "$py" - "$tmp/swmr.h5" "$tmp/open.h5" <<'PY'
import os, sys, h5py
for path, swmr in ((sys.argv[1], True), (sys.argv[2], False)):
    pid = os.fork()
    if pid == 0:  # a writer killed before closing: the superblock still says "open"
        f = h5py.File(path, "r+", libver="latest")
        if swmr:
            f.swmr_mode = True
        f.flush()
        os._exit(0)
    os.waitpid(pid, 0)
PY
  expect 0 "wrote" -- "$nf" import "$tmp/swmr.h5" -o "$tmp/swmr2.h5" --allow-uncovered
  expect 1 "open.h5: was not closed by the program that wrote it (the recorder was killed?) and cannot be opened as it is; run \`h5clear -s $tmp/open.h5\` to mark it closed" -- \
    "$nf" import "$tmp/open.h5" -o "$tmp/open2.h5" --allow-uncovered
else
  echo "skipped: the HDF5 cases (no python3-h5py)"
fi
exit $fail
