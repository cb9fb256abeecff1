#!/usr/bin/env bash
# Builds the Debian package lapsim-station_VERSION_amd64.deb: `station`, `rig` and `train` in
# /usr/bin, the shipped models and files in /usr/share/station/assets (where the station looks
# beside its executable), a .desktop entry and its icon. Needs only dpkg-deb and python3.
#
#   packaging/build-deb.sh                      # cargo build --release, then package
#   packaging/build-deb.sh --bin-dir DIR --fast # package binaries already built (tests)
#   options: --out DIR (default: dist)
set -euo pipefail
cd "$(dirname "$0")/.."

bin_dir="" out="dist" compress=(-Zxz)
while [ $# -gt 0 ]; do
  case "$1" in
    --bin-dir) bin_dir="$2"; shift 2 ;;
    --out) out="$2"; shift 2 ;;
    --fast) compress=(-Zgzip -z1); shift ;;
    *) echo "build-deb: unknown option $1" >&2; exit 2 ;;
  esac
done

if [ -z "$bin_dir" ]; then
  cargo build --release --locked --bin station --bin rig --bin train
  bin_dir="${CARGO_TARGET_DIR:-target}/release"
fi
for b in station rig train; do
  [ -x "$bin_dir/$b" ] || { echo "build-deb: $bin_dir/$b is missing (build the workspace first)" >&2; exit 1; }
done

version=$(sed -n 's/^version = "\(.*\)"/\1/p' Cargo.toml | head -1)
stage=$(mktemp -d)
trap 'rm -rf "$stage"' EXIT
root="$stage/lapsim-station"

for b in station rig train; do
  install -Dm755 "$bin_dir/$b" "$root/usr/bin/$b"
done
mkdir -p "$root/usr/share/station"
cp -r assets "$root/usr/share/station/assets"
install -Dm644 packaging/lapsim-station.desktop "$root/usr/share/applications/lapsim-station.desktop"
# The icon is drawn here, not downloaded: a tool shaft over a target ring.
mkdir -p "$root/usr/share/icons/hicolor/256x256/apps"
python3 - "$root/usr/share/icons/hicolor/256x256/apps/lapsim-station.png" <<'PY'
import math, struct, sys, zlib
n = 256
rows = []
for y in range(n):
    row = bytearray([0])
    for x in range(n):
        dx, dy = x - 128, y - 150
        r = math.hypot(dx, dy * 1.8)
        colour = (34, 40, 48)
        if 70 < r < 90 or r < 22:
            colour = (220, 60, 50)
        if abs(x - 0.35 * y - 80) < 7 and y < 150:
            colour = (200, 205, 215) if y > 120 else (60, 110, 230)
        row += bytes(colour)
    rows.append(bytes(row))
def chunk(tag, data):
    return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))
png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", n, n, 8, 2, 0, 0, 0))
png += chunk(b"IDAT", zlib.compress(b"".join(rows), 9)) + chunk(b"IEND", b"")
open(sys.argv[1], "wb").write(png)
PY

mkdir -p "$root/DEBIAN"
size=$(du -sk "$root" | cut -f1)
cat > "$root/DEBIAN/control" <<CONTROL
Package: lapsim-station
Version: $version
Architecture: amd64
Maintainer: lapsim team <lapsim@example.org>
Installed-Size: $size
Depends: libc6, libasound2, libudev1, libx11-6, libxcursor1, libxrandr2, libxi6, libxkbcommon-x11-0, libvulkan1, libgtk-3-0, libpq5
Recommends: mesa-vulkan-drivers, fonts-dejavu-core
Section: science
Priority: optional
Description: robot-assisted laparoscopy training station
 The station (demonstrations replayed on the rig, live scoring, practice records,
 study mode, vision), the rig tool (device link, calibration workbench) and the
 offline training tool, with the shipped model bundle and segmenter. ONNX Runtime
 for vision is installed separately (packaging/setup.sh).
CONTROL

mkdir -p "$out"
deb="$out/lapsim-station_${version}_amd64.deb"
dpkg-deb --build --root-owner-group "${compress[@]}" "$root" "$deb" >/dev/null
echo "$deb"
