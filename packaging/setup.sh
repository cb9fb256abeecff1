#!/usr/bin/env bash
# Installs what building, testing and running the station needs on Debian 12 / Ubuntu.
# Idempotent: a second run changes nothing. Needs root (or sudo) for the system packages.
#
#   - Debian packages: compiler tools, ALSA/udev/X11/Wayland headers for Bevy and serialport,
#     the Vulkan loader with Mesa's software driver (lavapipe) so a window renders without a
#     GPU, Xvfb for the screenshot tests, DejaVu fonts for the calibration report's plots, and
#     libclang for the V4L2 (USB camera) bindings that nokhwa generates at build time,
#     libpq (PostgreSQL's client library: a lab's records server) and a PostgreSQL server
#     for the lab tests (`packaging/test-postgres.sh` runs one of their own; the package's
#     own cluster is not used), and Slurm with munge for the cluster scripts' test
#     (`packaging/test-slurm.sh` starts a single-node Slurm of its own; no service is used).
#   - kubernetes-validate (PyPI), which checks packaging/cluster/'s Kubernetes manifests
#     against the API's schema offline.
#   - The ONNX Runtime shared library, unpacked from the PyPI `onnxruntime` wheel into
#     /usr/local/lib, which the dynamic loader searches by default, so `ort` (load-dynamic)
#     finds it without any environment variable.
set -euo pipefail

ORT_VERSION="${ORT_VERSION:-1.32.0}"
ORT_DEST=/usr/local/lib/libonnxruntime.so

if [ "$(id -u)" -eq 0 ]; then SUDO=""; else SUDO="sudo"; fi

packages=(
  build-essential pkg-config git curl ca-certificates unzip python3 python3-pip
  libasound2-dev libudev-dev
  libx11-dev libxcursor-dev libxrandr-dev libxi-dev libxkbcommon-dev libxkbcommon-x11-0
  libwayland-dev
  libvulkan1 mesa-vulkan-drivers vulkan-tools
  xvfb xauth
  fonts-dejavu-core
  libclang-dev
  libgtk-3-dev xdotool
  libpq-dev postgresql openssl
  slurm-wlm munge
)

missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing ${missing[*]}"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
else
  echo "setup: Debian packages present"
fi

if [ -f "$ORT_DEST" ]; then
  echo "setup: ONNX Runtime present at $ORT_DEST"
else
  echo "setup: fetching the onnxruntime wheel from PyPI"
  tmp=$(mktemp -d)
  trap 'rm -rf "$tmp"' EXIT
  python3 -m pip download --quiet --no-deps --only-binary=:all: -d "$tmp" "onnxruntime==${ORT_VERSION}" \
    || python3 -m pip download --quiet --no-deps --only-binary=:all: -d "$tmp" onnxruntime
  wheel=$(ls "$tmp"/onnxruntime-*.whl | head -1)
  unzip -q -o "$wheel" 'onnxruntime/capi/libonnxruntime.so*' -d "$tmp/x"
  lib=$(ls "$tmp"/x/onnxruntime/capi/libonnxruntime.so* | head -1)
  $SUDO install -m 0644 "$lib" "$ORT_DEST.partial"
  $SUDO mv "$ORT_DEST.partial" "$ORT_DEST"   # atomic: no half-written library
  $SUDO ldconfig || true
  echo "setup: ONNX Runtime $(basename "$wheel") installed at $ORT_DEST"
fi

# The Kubernetes manifests' schema check (packaging/test-k8s-manifests.sh), offline.
K8S_VALIDATE_VERSION="${K8S_VALIDATE_VERSION:-1.37.0}"
if python3 -m pip show -q kubernetes-validate >/dev/null 2>&1; then
  echo "setup: kubernetes-validate present"
else
  echo "setup: installing kubernetes-validate ${K8S_VALIDATE_VERSION} from PyPI"
  python3 -m pip install --quiet --disable-pip-version-check "kubernetes-validate==${K8S_VALIDATE_VERSION}"
fi

if ! command -v cargo >/dev/null 2>&1; then
  echo "setup: cargo not found. Install the Rust toolchain (1.95 or newer) with rustup, then rerun." >&2
  exit 1
fi
echo "setup: done"
