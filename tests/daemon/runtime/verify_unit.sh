#!/usr/bin/env bash
# systemd-analyze verify on the units (the service and its socket units, checked together
# so Service= and the sockets' triggers resolve), with ExecStart pointed at the built
# binary (verify checks that the executable exists). Skips (77) without systemd-analyze.
#   verify_unit.sh NAILFORCED UNIT...
set -euo pipefail
exe=$1
shift
command -v systemd-analyze >/dev/null || exit 77
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
names=()
for unit in "$@"; do
  sed "s|/usr/sbin/nailforced|$exe|" "$unit" > "$tmp/$(basename "$unit")"
  names+=("$tmp/$(basename "$unit")")
done
# --man=no: the Documentation= man pages are not installed on a build machine; the package
# test (tests/packaging/test_package.sh) verifies the installed units with their man pages.
out=$(systemd-analyze verify --man=no "${names[@]}" 2>&1) || { echo "$out"; exit 1; }
# verify exits 0 on some warnings: any line about our units is a failure.
if echo "$out" | grep -i "nailforced"; then exit 1; fi
echo "systemd-analyze verify: clean (${names[*]##*/})"
