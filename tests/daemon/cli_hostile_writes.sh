#!/usr/bin/env bash
# Issue 15's hostile pass over the offline commands that write (docs/cli.md, "Writing
# files"): import, fit, predict, report, atlas build and nailforce-phantom, each with a full
# disk (a small tmpfs in a private mount namespace: unshare -rm, no root needed), a
# read-only output directory, an existing output (a file, a directory, the input itself) and
# SIGINT in the middle of writing. Every case checks the exit code, that the message names
# the path given and never a temporary, that nothing that existed before changed and that
# no temporary is left.
#   cli_hostile_writes.sh NAILFORCE NAILFORCE_PHANTOM
# Exit 77 (skipped) only when the namespace cases cannot run (no unshare -rm) and nothing else
# failed; without strace only the SIGINT-at-the-Nth-write cases are left out (and said so).
set -uo pipefail
nf=$1 phantom=$2
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
cd "$tmp"
fail=0 skipped="" skip_rc=0
bad() { echo "FAIL: $*"; fail=1; }

# Everything under DIR (names, sizes, contents): what must not change.
fp() { (cd "$1" && find . -mindepth 1 -printf '%p %s\n' | sort && find . -type f -exec md5sum {} + | sort) | md5sum; }
export -f fp

# check CASE OUTPUT RC WANT_RC PATTERN: the exit code, the message, no temporary named.
check() {
  local name=$1 out=$2 rc=$3 want=$4 pattern=$5
  [ "$rc" = "$want" ] || bad "$name: exit $rc, want $want; output: $out"
  grep -qE -- "$pattern" <<<"$out" || bad "$name: message does not match '$pattern': $out"
  if grep -q 'tmp-' <<<"$out"; then bad "$name: the message names a temporary: $out"; fi
  return 0
}
no_temporaries() {  # CASE DIR...
  local name=$1; shift
  local left; left=$(find "$@" -name '*.tmp*' 2>/dev/null)
  [ -z "$left" ] || bad "$name: temporaries left: $left"
}

# ---- inputs: small and quick ----------------------------------------------------------
mkdir in
"$phantom" -q -o in/cal --size 160x120 --points 60 || exit 1
"$nf" import -q in/cal -o in/cal.h5 >/dev/null || exit 1
"$nf" fit -q in/cal.h5 -o in/m.h5 >/dev/null || exit 1
"$nf" report -q in/m.h5 in/cal.h5 -o in/r0 >/dev/null || exit 1
for i in 0 1; do
  "$phantom" -q -o in/d$i --subject $i --subject-seed 11 --seed $((700 + i)) --directions --recordings 3 \
    --per-class 2 --size 160x120 || exit 1
done
ph_args=(-q --size 64x48 --points 12)
"$phantom" "${ph_args[@]}" -o in/ph0 || exit 1
test -f in/r0/.nailforce-report || bad "a report has no .nailforce-report marker"
test -f in/ph0/.nailforce-phantom || bad "a phantom session has no .nailforce-phantom marker"
I=$tmp/in

# The commands, writing into the current directory. $out is the output each one names.
cmd_import=("$nf" import -q "$I/cal" -o s.h5)
cmd_fit=("$nf" fit -q "$I/cal.h5" -o m.h5)
cmd_predict=("$nf" predict -q "$I/m.h5" "$I/cal.h5" -o p.csv)
cmd_report=("$nf" report -q "$I/m.h5" "$I/cal.h5" -o r)
cmd_atlas=("$nf" atlas build -q "$I/d0" "$I/d1" -o a.h5 --resolution 10)
cmd_phantom=("$phantom" "${ph_args[@]}" --seed 9 -o ph --force)
# An existing output of each, made before the command: it must survive a failure.
prep_import="echo old > s.h5" prep_fit="echo old > m.h5" prep_predict="echo old > p.csv"
prep_report="cp -r '$I/r0' r" prep_atlas="echo old > a.h5" prep_phantom="cp -r '$I/ph0' ph"
kb() { echo $(( $(du -sk "$1" | cut -f1) + $2 )); }
# Sizes of the full disks [KiB]: the existing output fits, the new one does not.
size_import=1024 size_fit=512 size_predict=8 size_report=$(kb "$I/r0" 64) size_atlas=16
size_phantom=$(kb "$I/ph0" 64)
declare -A full_msg=(
  [import]='s\.h5(:/frames/images)?: cannot write.*disk full' [fit]='m\.h5: cannot write \(No space left on device\)'
  [predict]='p\.csv: cannot write \(No space left on device\)' [report]='r/[a-z_]+\.png: cannot write \(No space left on device\)'
  [atlas]='a\.h5: cannot write \(No space left on device\)' [phantom]='ph/.*: cannot write \(No space left on device\)')
declare -A ro_msg=(
  [import]='s\.h5: cannot write in the current directory \(Read-only file system\)'
  [fit]='m\.h5: cannot write in the current directory \(Read-only file system\)'
  [predict]='p\.csv: cannot write in the current directory \(Read-only file system\)'
  [report]='r: cannot create \(Read-only file system\)'
  [atlas]='a\.h5: cannot write in the current directory \(Read-only file system\)'
  [phantom]='ph: cannot create \(Read-only file system\)')

# ---- a full disk and a read-only directory (a tmpfs in a private mount namespace) ------
# in_namespace SIZE_KB PREP MODE CMD...: CMD in a fresh tmpfs (MODE ro: remounted read-only
# after PREP); prints its output, "RC=n", and "UNCHANGED" if the tmpfs is as before.
in_namespace() {
  local kb=$1 prep=$2 mode=$3; shift 3
  mkdir -p "$tmp/disk"
  unshare -rm bash -c '
    mount -t tmpfs -o size="$1"k tmpfs "$2" || { echo "RC=mount-failed"; exit 0; }
    cd "$2" && eval "$3" || echo "PREP failed"
    if [ "$4" = ro ]; then mount -o remount,ro "$2" || echo "RC=remount-failed"; fi
    before=$(fp .)
    shift 4
    "$@" 2>&1; echo "RC=$?"
    [ "$(fp .)" = "$before" ] && echo UNCHANGED
    find . -name "*.tmp*" | sed "s/^/LEFT: /"' _ "$kb" "$tmp/disk" "$prep" "$mode" "$@"
}
if unshare -rm true 2>/dev/null; then
  for c in import fit predict report atlas phantom; do
    declare -n cmd=cmd_$c prep=prep_$c size=size_$c
    for mode in full ro; do
      res=$(in_namespace "$size" "$prep" "$mode" "${cmd[@]}")
      rc=$(sed -n 's/^RC=//p' <<<"$res") out=$(grep -v '^RC=\|^UNCHANGED$\|^LEFT: ' <<<"$res")
      if [ "$mode" = full ]; then pattern=${full_msg[$c]}; else pattern=${ro_msg[$c]}; fi
      check "$c, $mode disk" "$out" "$rc" 1 "$pattern"
      grep -qx UNCHANGED <<<"$res" || bad "$c, $mode disk: the existing output or the directory changed"
      if grep -q '^LEFT: ' <<<"$res"; then bad "$c, $mode disk: $(grep '^LEFT: ' <<<"$res")"; fi
    done
    unset -n cmd prep size
  done
else
  skipped="full disk and read-only cases (unshare -rm unavailable)" skip_rc=77
fi

# ---- an existing output -----------------------------------------------------------------
mkdir e && cd e
for c in import fit predict atlas; do
  declare -n cmd=cmd_$c
  name=${cmd[-1]}
  [ "$c" = atlas ] && name=${cmd[-3]}
  # A directory where the file should go: refused, untouched.
  mkdir "$name" && echo mine > "$name/keep"
  before=$(fp .)
  out=$("${cmd[@]}" 2>&1); rc=$?
  check "$c -o a directory" "$out" "$rc" 1 "$name: is a directory; give the name of the file to write"
  [ "$(fp .)" = "$before" ] || bad "$c -o a directory: something changed"
  rm -r "$name"
  # A file: replaced once the new one is complete (the documented behaviour).
  echo old > "$name"
  out=$("${cmd[@]}" 2>&1); rc=$?
  check "$c -o an existing file" "$out" "$rc" 0 "wrote $name"
  grep -qx old "$name" && bad "$c -o an existing file: not replaced"
  no_temporaries "$c -o an existing file" .
  rm -f "$name"
  unset -n cmd
done
# The output is one of the inputs: refused, the input kept.
cp "$I/cal.h5" "$I/m.h5" .
before=$(fp .)
out=$("$nf" import -q cal.h5 -o cal.h5 2>&1); rc=$?
check "import onto its input" "$out" $rc 1 "cal\.h5: is also an input of this command"
out=$("$nf" fit -q cal.h5 -o cal.h5 2>&1); rc=$?
check "fit onto its input" "$out" $rc 1 "cal\.h5: is also an input of this command"
out=$("$nf" predict -q m.h5 cal.h5 -o m.h5 2>&1); rc=$?
check "predict onto its model" "$out" $rc 1 "m\.h5: is also an input of this command"
[ "$(fp .)" = "$before" ] || bad "an output naming an input: something changed"
rm -f cal.h5 m.h5
# report: the issue's case (the directory holds the model and session it is given, and notes).
mkdir v && cp "$I/m.h5" "$I/cal.h5" v/ && echo notes > v/notes.txt
echo text > afile
before=$(fp .)
out=$("$nf" report -q v/m.h5 v/cal.h5 -o v 2>&1); rc=$?
check "report -o a directory with other files" "$out" $rc 1 \
  "v: holds files that are not a nailforce report \(cal\.h5, m\.h5, notes\.txt\); refused, nothing deleted"
out=$(cd v && "$nf" report -q m.h5 cal.h5 -o . 2>&1); rc=$?
check "report -o ." "$out" $rc 1 "\.: is the current directory or holds it; refused, nothing deleted"
out=$("$nf" report -q v/m.h5 v/cal.h5 -o afile 2>&1); rc=$?
check "report -o a file" "$out" $rc 1 "afile: exists and is not a directory; refused, nothing changed"
[ "$(fp .)" = "$before" ] || bad "report -o a directory with other files / . / a file: something changed"
# An earlier report is replaced; one the user added a file to is refused.
cp -r "$I/r0" r && echo old > r/report.md
out=$("${cmd_report[@]}" 2>&1); rc=$?
check "report -o an earlier report" "$out" $rc 0 "wrote r/index.html"
grep -qx old r/report.md && bad "report -o an earlier report: not replaced"
test -f r/.nailforce-report || bad "report -o an earlier report: no marker"
echo mine > r/mine.txt
before=$(fp .)
out=$("${cmd_report[@]}" 2>&1); rc=$?
check "report -o a report holding another file" "$out" $rc 1 "r: an earlier report, but it also holds mine\.txt"
[ "$(fp .)" = "$before" ] || bad "report -o a report holding another file: something changed"
# nailforce-phantom: an existing directory needs --force, and --force replaces only a phantom session.
cp -r "$I/ph0" ph
mkdir notph && echo mine > notph/notes.txt
before=$(fp .)
out=$("$phantom" "${ph_args[@]}" -o ph 2>&1); rc=$?
check "phantom -o an existing directory" "$out" $rc 1 "output directory ph already exists \(use --force"
out=$("$phantom" "${ph_args[@]}" -o notph --force 2>&1); rc=$?
check "phantom --force onto another directory" "$out" $rc 1 "notph: holds files that are not a nailforce phantom session \(notes\.txt\)"
out=$("$phantom" "${ph_args[@]}" -o afile --force 2>&1); rc=$?
check "phantom --force onto a file" "$out" $rc 1 "afile: exists and is not a directory"
[ "$(fp .)" = "$before" ] || bad "phantom: a refused output changed"
out=$("${cmd_phantom[@]}" 2>&1); rc=$?
check "phantom --force onto an earlier phantom session" "$out" $rc 0 ""
cmp -s ph/forces.csv "$I/ph0/forces.csv" && bad "phantom --force: the earlier session was not replaced"
no_temporaries "existing outputs" .
cd "$tmp"

# ---- SIGINT in the middle of writing ----------------------------------------------------
mkdir s && cd s
# A real Ctrl-C during a long import (job control on, so the background job gets SIGINT).
"$phantom" -q -o "$I/big" --size 320x240 --points 15 --frames all --png-compression 1 --no-pose-jitter || exit 1
echo old > s.h5
set -m
"$nf" import -q "$I/big" -o s.h5 >/dev/null 2>&1 &
pid=$!
for _ in $(seq 1000); do
  compgen -G 's.h5.tmp-*' >/dev/null && break
  sleep 0.01
done
compgen -G 's.h5.tmp-*' >/dev/null || bad "import: no temporary seen while it wrote (too fast to interrupt?)"
kill -INT "$pid"
wait "$pid" 2>/dev/null; rc=$?
set +m
[ "$rc" = 130 ] || bad "import interrupted by SIGINT: exit $rc, want 130"
grep -qx old s.h5 || bad "import interrupted by SIGINT: the existing s.h5 changed"
no_temporaries "import interrupted by SIGINT" .
rm -f s.h5
# Every command, interrupted by a SIGINT that strace delivers at its Nth write: the
# temporary exists and is partly written (or complete, not yet renamed) at that moment.
if strace -o /dev/null true 2>/dev/null; then
  declare -A sigint_at=([import]=pwrite64:when=5 [fit]=write:when=1 [predict]=write:when=1
                        [report]=write:when=3 [atlas]=write:when=1 [phantom]=write:when=8)
  for c in import fit predict report atlas phantom; do
    declare -n cmd=cmd_$c prep=prep_$c
    rm -rf ./* && eval "$prep"
    before=$(fp .)
    at=${sigint_at[$c]}
    strace -f -o /dev/null -e trace="${at%%:*}" -e inject="${at%%:*}:signal=SIGINT:${at#*:}" "${cmd[@]}" >/dev/null 2>&1
    rc=$?
    [ "$rc" = 130 ] || bad "$c, SIGINT at ${at}: exit $rc, want 130"
    [ "$(fp .)" = "$before" ] || bad "$c, SIGINT at ${at}: the existing output changed or something was left: $(ls -A)"
    unset -n cmd prep
  done
else
  skipped="$skipped${skipped:+; }SIGINT at a write (strace cannot trace here; the real Ctrl-C case ran)"
fi
cd "$tmp"

if [ -n "$skipped" ]; then
  echo "skipped: $skipped"
  [ "$fail" = 0 ] && [ "$skip_rc" = 77 ] && exit 77
fi
[ "$fail" = 0 ] && echo "hostile writes OK"
exit $fail
