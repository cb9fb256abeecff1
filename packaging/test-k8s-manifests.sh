#!/usr/bin/env bash
# The Kubernetes manifests of packaging/cluster/ checked against the Kubernetes API's schema
# (strict: an unknown or misspelt field fails), offline, with the PyPI package
# kubernetes-validate (installed by packaging/setup.sh). This checks their form, not a run:
# no cluster is started here (packaging/test-slurm.sh runs the Slurm scripts for real).
#
#   bash packaging/test-k8s-manifests.sh [KUBERNETES_VERSION]   # default: the package's newest
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
if ! python3 -c 'import kubernetes_validate' 2>/dev/null; then
  echo "test-k8s-manifests: kubernetes-validate not found; run packaging/setup.sh" >&2
  exit 1
fi
version=()
if [ $# -gt 0 ]; then version=(--kubernetes-version "$1"); fi
python3 -m kubernetes_validate --strict "${version[@]}" "$here"/cluster/*.yaml
