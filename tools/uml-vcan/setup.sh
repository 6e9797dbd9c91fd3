#!/bin/bash
# tools/uml-vcan/setup.sh: once per machine. Puts a User-Mode-Linux kernel (>= 6.13) with the
# SocketCAN modules into $UMLVCAN_DIR, so that run.sh can boot a guest that has vcan.
#
# Uses apt-get against Debian's own mirror: the indexes are signature-checked with the Debian
# archive keyring and every .deb is checked against the sha256 in those indexes and in
# packages.lock. Installs nothing system-wide. A finished install is left alone (exit 0 at once).
#
#   setup.sh            install if needed
#   setup.sh --check    exit 0 if installed and current, 1 if not; changes nothing
#   setup.sh --force    reinstall (downloaded .debs are reused when their sha256 still matches)
#
# Env: UMLVCAN_DIR    install folder, default /var/tmp/umlvcan, at most 21 characters
#      UMLVCAN_MIRROR Debian mirror URL, default the first one in this machine's apt sources
#      UMLVCAN_STRICT 1 = fail when a version pinned in packages.lock is gone from the mirror,
#                     instead of falling back to the suite's current version with a warning
set -euo pipefail

HERE=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
LOCK_FILE=$HERE/packages.lock
LAYOUT=2 # bump when the install layout changes, so that old installs are redone
D=${UMLVCAN_DIR:-/var/tmp/umlvcan}

say() { echo "uml-vcan setup: $*" >&2; }
die() {
  say "error: $*"
  exit 1
}

mode=install
case ${1:-} in
  "") ;;
  --check) mode=check ;;
  --force) mode=force ;;
  *) die "unknown argument '$1' (use --check or --force)" ;;
esac

# "$D/ld.so" overwrites "/lib64/ld-linux-x86-64.so.2" (27 characters + NUL) inside the kernel ELF.
case $D in /*) ;; *) die "UMLVCAN_DIR must be an absolute path, got '$D'" ;; esac
[ ${#D} -le 21 ] || die "UMLVCAN_DIR='$D' has ${#D} characters, at most 21 fit: \"\$UMLVCAN_DIR/ld.so\" is patched into the kernel binary in place of /lib64/ld-linux-x86-64.so.2"
[[ $D =~ ^[A-Za-z0-9/._-]+$ ]] || die "UMLVCAN_DIR='$D' may contain only letters, digits and / . _ -"
[ -r "$LOCK_FILE" ] || die "$LOCK_FILE is missing"

# Stamp = layout + pins: editing packages.lock redoes the install.
want_stamp="layout $LAYOUT lock $(sha256sum <"$LOCK_FILE" | cut -d' ' -f1)"
installed() {
  [ -f "$D/.installed" ] && [ "$(head -n1 "$D/.installed")" = "$want_stamp" ] &&
    [ -x "$D/linux.uml" ] && [ -x "$D/init" ] && [ -x "$D/busybox" ]
}
if [ "$mode" = check ]; then installed && exit 0 || exit 1; fi

for t in apt-get apt-cache dpkg dpkg-deb perl sha256sum flock timeout; do
  command -v "$t" >/dev/null || die "'$t' not found: it is needed to fetch and unpack the Debian packages"
done
KEYRING=/usr/share/keyrings/debian-archive-keyring.gpg
[ -r "$KEYRING" ] || die "$KEYRING is missing: install the debian-archive-keyring package"

mkdir -p "$D" || die "cannot create $D"
# Two first-time vcan-run calls in parallel must not build the same folder at once.
exec 9>"$D/.setup.lock"
flock -w 900 9 || die "timed out waiting for another setup.sh (lock $D/.setup.lock)"
if [ "$mode" = install ] && installed; then exit 0; fi

t_start=$(date +%s.%N)
say "installing into $D"
# Keep the .deb cache (debs/) and the lock; everything else is rebuilt.
find "$D" -mindepth 1 -maxdepth 1 ! -name debs ! -name .setup.lock -exec rm -rf {} +
mkdir -p "$D"/apt/lists/partial "$D"/apt/cache/archives/partial "$D"/debs "$D"/x "$D"/dl

MIRROR=${UMLVCAN_MIRROR:-}
if [ -z "$MIRROR" ]; then
  # The mirror this machine's apt already uses (first non-security main archive URI).
  MIRROR=$(grep -hoE '^(URIs:[[:space:]]*|deb[[:space:]]+(\[[^]]*\][[:space:]]+)?)[a-z]+://[^[:space:]]+' \
    /etc/apt/sources.list.d/*.sources /etc/apt/sources.list 2>/dev/null | grep -v -- '-security' |
    grep -oE '[a-z]+://[^[:space:]]+' | head -n1 || true)
fi
[ -n "$MIRROR" ] || die "no Debian mirror found in /etc/apt/sources.list{,.d}; set UMLVCAN_MIRROR=http://deb.debian.org/debian"

APT=(-qq -o Dir::Etc::SourceList="$D/apt/sources.list" -o Dir::Etc::SourceParts=/dev/null
  -o Dir::State::Lists="$D/apt/lists" -o Dir::Cache="$D/apt/cache" -o Debug::NoLocking=1
  -o APT::Sandbox::User=root -o Acquire::Retries=3)
updated=0
apt_update() {
  [ $updated = 1 ] && return 0
  local suites s
  suites=$(grep -v '^#' "$LOCK_FILE" | awk 'NF {print $2}' | sort -u)
  for s in $suites sid; do echo "deb [signed-by=$KEYRING] $MIRROR $s main"; done | sort -u >"$D/apt/sources.list"
  say "reading package indexes from $MIRROR (${suites//$'\n'/ } sid)"
  # --error-on=any: by default apt only warns when an index cannot be fetched.
  apt-get "${APT[@]}" --error-on=any update ||
    die "apt-get update against $MIRROR failed: no network, mirror down, or the archive keyring cannot verify it"
  updated=1
}
index_sha() { { apt-cache "${APT[@]}" show "$1" 2>/dev/null || true; } | sed -n 's/^SHA256: //p' | head -n1; }
deb_sha() { sha256sum <"$1" | cut -d' ' -f1; }

# fetch PKG SUITE VERSION SHA256: leaves the .deb in $D/debs and records what it used.
fetch() {
  local pkg=$1 suite=$2 ver=$3 sha=$4 deb f got want used_ver=$3 s
  for deb in "$D"/debs/"${pkg}"_*.deb; do
    if [ -f "$deb" ] && [ "$(deb_sha "$deb")" = "$sha" ]; then
      say "cached   $pkg $ver"
      printf '%s %s %s %s\n' "$pkg" "$ver" "$sha" "pinned" >>"$D/versions"
      return 0
    fi
  done
  apt_update
  local spec="$pkg=$ver"
  want=$(index_sha "$spec")
  if [ -z "$want" ]; then
    [ "${UMLVCAN_STRICT:-0}" = 1 ] && die "$pkg $ver (pinned in $LOCK_FILE) is no longer on $MIRROR, and UMLVCAN_STRICT=1"
    for s in "$suite" sid; do
      spec="$pkg/$s"
      want=$(index_sha "$spec")
      [ -n "$want" ] && break
    done
    [ -n "$want" ] || die "$pkg is in none of the suites $suite, sid on $MIRROR"
    used_ver=$(apt-cache "${APT[@]}" show "$spec" | sed -n 's/^Version: //p' | head -n1)
    say "warning: $pkg $ver (pinned) is gone from the mirror; using $used_ver from $s instead."
    say "warning: once the tests pass, pin it in $LOCK_FILE:  $pkg $s $used_ver $want"
  fi
  rm -f "$D"/dl/*
  (cd "$D/dl" && apt-get "${APT[@]}" download "$spec") || die "apt-get download $spec from $MIRROR failed"
  f=$(find "$D/dl" -name '*.deb' | head -n1)
  [ -n "$f" ] || die "apt-get download $spec left no .deb"
  got=$(deb_sha "$f")
  [ "$got" = "$want" ] || die "$spec: sha256 $got does not match apt's index ($want)"
  if [ "$used_ver" = "$ver" ] && [ "$got" != "$sha" ]; then
    die "$spec: sha256 $got does not match $LOCK_FILE ($sha): the archive rebuilt this version; check it and update the pin"
  fi
  rm -f "$D"/debs/"${pkg}"_*.deb
  mv "$f" "$D/debs/"
  say "fetched  $pkg $used_ver ($(du -h "$D/debs/$(basename "$f")" | cut -f1))"
  printf '%s %s %s %s\n' "$pkg" "$used_ver" "$got" "$([ "$used_ver" = "$ver" ] && echo pinned || echo FALLBACK)" >>"$D/versions"
}

: >"$D/versions"
while read -r pkg suite ver sha; do
  case $pkg in '' | \#*) continue ;; esac
  [ -n "$sha" ] || die "$LOCK_FILE: line for '$pkg' needs: package suite version sha256"
  fetch "$pkg" "$suite" "$ver" "$sha"
done <"$LOCK_FILE"
for p in user-mode-linux libc6 busybox-static; do
  grep -q "^$p " "$D/versions" || die "$LOCK_FILE does not list $p"
done

for f in "$D"/debs/*.deb; do dpkg-deb -x "$f" "$D/x" || die "dpkg-deb -x $f failed (corrupt download?)"; done

# Kernels before 6.13 die on this CPU ("ptrace set fp regs failed"): its register area is larger
# than older UML expects.
V=$(find "$D/x/usr/lib/uml/modules" -mindepth 1 -maxdepth 1 -printf '%f\n' 2>/dev/null | head -n1)
[ -n "$V" ] || die "the user-mode-linux package has no /usr/lib/uml/modules"
[ "$(printf '%s\n' 6.13 "$V" | sort -V | head -n1)" = 6.13 ] || die "UML kernel $V is older than 6.13"
# UML needs a newer glibc than an old host may have: check the packaged one satisfies it.
uml_deb=$(ls "$D"/debs/user-mode-linux_*.deb)
need=$(dpkg-deb -f "$uml_deb" Depends | sed -n 's/.*libc6 (>= \([^)]*\)).*/\1/p')
libc_ver=$(awk '$1 == "libc6" {print $2}' "$D/versions")
if [ -n "$need" ] && ! dpkg --compare-versions "$libc_ver" ge "$need"; then
  die "user-mode-linux needs libc6 >= $need but packages.lock gives $libc_ver"
fi

mkdir -p "$D/lib" "$D/modules/$V"
cp -a "$D"/x/usr/lib/x86_64-linux-gnu/. "$D/lib/"
[ -e "$D/lib/ld-linux-x86-64.so.2" ] || die "libc6 package has no ld-linux-x86-64.so.2"
ln -sfn "$D/lib/ld-linux-x86-64.so.2" "$D/ld.so"
(cd "$D/x/usr/lib/uml/modules/$V" && cp --parents kernel/net/can/*.ko kernel/net/can/j1939/*.ko \
  kernel/drivers/net/can/*.ko kernel/drivers/net/can/dev/*.ko "$D/modules/$V/") ||
  die "CAN modules missing from the UML package (kernel/net/can, kernel/drivers/net/can)"
cp "$D/x/bin/busybox" "$D/busybox" || die "busybox-static has no /bin/busybox"

# Repoint the kernel's ELF interpreter to the packaged loader: a same-length, NUL-padded patch.
grep -qa '/lib64/ld-linux-x86-64.so.2' "$D/x/usr/bin/linux.uml" || die "linux.uml has no /lib64/ld-linux-x86-64.so.2 interpreter to patch"
perl -0777 -pe 's{/lib64/ld-linux-x86-64\.so\.2\0}{my $n="'"$D"'/ld.so"; $n . ("\0" x (28-length $n))}e' \
  "$D/x/usr/bin/linux.uml" >"$D/linux.uml.new"
[ "$(stat -c %s "$D/linux.uml.new")" = "$(stat -c %s "$D/x/usr/bin/linux.uml")" ] || die "patching linux.uml changed its size"
grep -qa "$D/ld.so" "$D/linux.uml.new" || die "patching the interpreter of linux.uml failed"
chmod +x "$D/linux.uml.new"

# PID 1 of the guest. The guest's / is the host's / (hostfs); run.sh leaves the job in $VCAN_JOB.
cat >"$D/init" <<INIT
#!$D/busybox sh
B=$D/busybox
J=\$VCAN_JOB
vmfail() { echo "uml-vcan guest: \$*" >> \$J/vmerr; \$B sync; \$B poweroff -f; }
\$B mount -t proc proc /proc || vmfail "mount /proc failed"
\$B mount -t sysfs sysfs /sys
\$B mkdir -p /dev/shm /dev/pts
\$B mount -t tmpfs tmpfs /dev/shm; \$B mount -t devpts devpts /dev/pts
M=$D/modules/\$(\$B uname -r)/kernel
for k in net/can/can net/can/can-raw net/can/can-bcm net/can/can-gw net/can/j1939/can-j1939 \\
         drivers/net/can/dev/can-dev drivers/net/can/vcan drivers/net/can/vxcan; do
  \$B insmod \$M/\$k.ko 2>> \$J/err || echo "uml-vcan guest: insmod \$k failed" >> \$J/err
done
\$B ip link set lo up
IFS=,
for i in \${VCAN_IFACES:-vcan0}; do
  \$B ip link add dev \$i type vcan 2>> \$J/vmerr && \$B ip link set \$i mtu 72 up 2>> \$J/vmerr ||
    vmfail "could not create \$i"
done
unset IFS
/bin/bash \$J/run.sh >> \$J/out 2>> \$J/err < /dev/null
echo \$? > \$J/rc
\$B sync
\$B poweroff -f
INIT
chmod +x "$D/init"
rm -rf "$D/x" "$D/apt" "$D/dl"
mv "$D/linux.uml.new" "$D/linux.uml"

{
  echo "$want_stamp"
  echo "UML $V"
  cat "$D/versions"
} >"$D/.installed"
t_fetch=$(date +%s.%N)

# Boot once: a setup that cannot boot a guest is no setup.
if ! out=$(UMLVCAN_DIR=$D UML_TIMEOUT=120 "$HERE/run.sh" /bin/sh -c 'test -e /proc/net/can/stats && ip link show vcan0 >/dev/null && echo vcan-ok' 2>&1) ||
  [ "${out##*$'\n'}" != vcan-ok ]; then
  rm -f "$D/.installed"
  die "test boot of the UML guest failed:"$'\n'"$out"
fi
t_end=$(date +%s.%N)
secs() { awk -v a="$1" -v b="$2" 'BEGIN { printf "%.1f", b - a }'; }
say "UML $V ready in $D ($(du -sh --exclude=debs "$D" | cut -f1), plus $(du -sh "$D/debs" | cut -f1) of cached .debs):" \
  "install $(secs "$t_start" "$t_fetch") s, test boot $(secs "$t_fetch" "$t_end") s"
sed -n '3,$p' "$D/.installed" | while read -r p v s how; do say "  $p $v ($how) sha256 $s"; done
