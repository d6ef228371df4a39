#!/usr/bin/env bash
# The project's one test command: `bash scripts/test.sh` (CI runs it as root with CI=true on
# a fresh Debian machine). Installs what it needs (idempotently), then runs formatting,
# lints, the workspace tests (including the Python reader test), the Debian package's test
# (it installs and purges the package on this machine), the SocketCAN tests in a VM
# (vm/run-tests.sh) and a short fuzzing run, and fails loudly on the first failure.
set -euo pipefail

cd "$(dirname "${BASH_SOURCE[0]}")/.."
root="$(pwd)"
step() { printf '\n==> %s\n' "$*"; }
export CARGO_TERM_COLOR="${CARGO_TERM_COLOR:-always}"
# One full build: incremental caches (4.5 GiB of a clean run) only pay back on a rebuild.
export CARGO_INCREMENTAL="${CARGO_INCREMENTAL:-0}"

# --- dependencies ------------------------------------------------------------------------
apt_packages=(qemu-system-x86 cpio busybox-static can-utils binutils xz-utils zstd gcc g++ jq
  python3 python3-venv python3-seccomp liburdfdom-tools systemd chromium lintian dpkg-dev man-db)
as_root() { if [[ $(id -u) -eq 0 ]]; then "$@"; else sudo "$@"; fi; }
missing=()
for p in "${apt_packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
# The VM stage downloads a kernel package with apt; make sure the lists exist.
if [[ ${#missing[@]} -gt 0 || ! -d vm/cache/kernel ]]; then
  step "apt: installing ${missing[*]:-nothing (refreshing lists for the kernel download)}"
  as_root apt-get update -qq
  if [[ ${#missing[@]} -gt 0 ]]; then
    as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}"
  fi
fi
if command -v rustup >/dev/null; then
  rustup component add rustfmt clippy >/dev/null 2>&1 || true
fi
venv="$root/target/py-venv"
if ! "$venv/bin/python" -c 'import iceoryx2' 2>/dev/null; then
  step "python: iceoryx2 into $venv"
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q iceoryx2==0.10.0
fi
# OpenCV (projectPoints, undistortPoints, calibrateCamera, stereoCalibrate, FileStorage) and
# PyYAML (Kalibr camchains) are the second parties of the camera-model tests.
if ! "$venv/bin/python" -c 'import cv2, yaml' 2>/dev/null; then
  step "python: opencv-python-headless, PyYAML into $venv"
  "$venv/bin/pip" install -q opencv-python-headless==4.10.0.84 PyYAML==6.0.2
fi
# The independent URDF reader of cli/tests/urdf.rs (check_urdf comes from liburdfdom-tools).
if ! "$venv/bin/python" -c 'import yourdfpy' 2>/dev/null; then
  step "python: yourdfpy into $venv"
  "$venv/bin/pip" install -q yourdfpy==0.0.60
fi

# python-can (an independent writer of candump -l logs), PyPI's mcap reader and jsonschema are
# the second parties of the recording import test (cli/tests/record_import.rs).
if ! "$venv/bin/python" -c 'import can, mcap, jsonschema' 2>/dev/null; then
  step "python: python-can, mcap, jsonschema into $venv"
  "$venv/bin/pip" install -q python-can==4.6.1 mcap==1.6.0 jsonschema==4.26.0
fi

# eclipse-zenoh is the independent Zenoh client of the fleet bridge's test (cli/tests/fleet.rs).
if ! "$venv/bin/python" -c 'import zenoh' 2>/dev/null; then
  step "python: eclipse-zenoh into $venv"
  "$venv/bin/pip" install -q eclipse-zenoh==1.10.2
fi

# websocket-client drives headless Chromium over the DevTools protocol in the calibration
# report's browser test (cli/tests/report.rs, cli/tests/report_chromium.py).
if ! "$venv/bin/python" -c 'import websocket' 2>/dev/null; then
  step "python: websocket-client into $venv"
  "$venv/bin/pip" install -q websocket-client==1.8.0
fi

# --- checks ------------------------------------------------------------------------------
step "cargo fmt --all --check (and the fuzz workspace)"
cargo fmt --all --check
cargo fmt --manifest-path drivers/fuzz/Cargo.toml --check

step "cargo clippy --workspace --all-targets -- -D warnings"
cargo clippy --workspace --all-targets -- -D warnings
step "cargo clippy (all features: mock, vcan tests, sim publishers)"
cargo clippy --workspace --all-targets --all-features -- -D warnings

step "cargo test --workspace"
export ECOSELF_PYTHON="$venv/bin/python"
# The camera pipeline test records what the reference pipeline published; the daemon's VM
# test calibrates from it (the VM has no Python).
export ECOSELF_PIPELINE_RECORDING="$root/target/pipeline-detections.bin"
rm -f "$ECOSELF_PIPELINE_RECORDING"
cargo test --workspace
[[ -s "$ECOSELF_PIPELINE_RECORDING" ]] || { echo "the camera pipeline test wrote no recording" >&2; exit 1; }

step "the fleet bridge: cargo test -p ecoself-cli --features fleet (Zenoh, off by default)"
cargo test -p ecoself-cli --features fleet --bin ecoself --test fleet

# --- the Debian package ------------------------------------------------------------------
step "Debian package: build, lintian, install, check, purge (packaging/deb/test.sh)"
as_root bash packaging/deb/test.sh

# --- SocketCAN on a real kernel stack ----------------------------------------------------
step "building the vcan tests"
vcan_bin=$(cargo test -p ecoself-tests --features vcan --test vcan --no-run --message-format=json \
  | grep -o '"executable":"[^"]*"' | cut -d'"' -f4 | grep '/vcan-' | tail -1)
[[ -x "$vcan_bin" ]] || { echo "vcan test binary not found" >&2; exit 1; }
daemon_vcan_bin=$(cargo test -p ecoself-tests --features vcan --test daemon_vcan --no-run --message-format=json \
  | grep -o '"executable":"[^"]*"' | cut -d'"' -f4 | grep '/daemon_vcan-' | tail -1)
[[ -x "$daemon_vcan_bin" ]] || { echo "daemon vcan test binary not found" >&2; exit 1; }

cargo build -p sim --features publish --bin ecoself-sim-can --bin ecoself-sim-detections
cargo build -p ecoself-cli --bin ecoself

step "SocketCAN tests (vm/run-tests.sh)"
# One test at a time: the daemon tests run in real time on the VM's two emulated CPUs.
# The daemon tests also record a live run (ecoself record), which comes back for the replay below.
# With it, candump's log of the same bus and the VM's clock offset, for the candump import.
export ECOSELF_VM_RECORDING="$root/target/vm-recording.mcap" ECOSELF_VM_CANDUMP="$root/target/vm-candump.log" \
  ECOSELF_VM_CLOCK="$root/target/vm-clock.txt"
rm -f "$ECOSELF_VM_RECORDING" "$ECOSELF_VM_CANDUMP" "$ECOSELF_VM_CLOCK"
# --timeout: about 10 minutes in a quiet run; a starved one may take the false-alarm test's
# whole 11-minute scenario.
bash vm/run-tests.sh --timeout 1800 --with target/debug/ecoself-sim-can --with target/debug/ecoself-sim-detections \
  --with target/debug/ecoself \
  --file ECOSELF_PIPELINE_RECORDING="$ECOSELF_PIPELINE_RECORDING" \
  --out ECOSELF_VM_RECORDING="$ECOSELF_VM_RECORDING" --out ECOSELF_VM_CANDUMP="$ECOSELF_VM_CANDUMP" \
  --out ECOSELF_VM_CLOCK="$ECOSELF_VM_CLOCK" \
  "$vcan_bin --test-threads=1" "$daemon_vcan_bin --test-threads=1 --nocapture"

step "replaying the VM's recorded run on the host"
cargo test -p ecoself-tests --features vm-recording --test vm_recording -- --nocapture

# --- fuzzing -----------------------------------------------------------------------------
step "fuzz the CAN decoder and config (drivers/fuzz/run.sh)"
bash drivers/fuzz/run.sh "${ECOSELF_FUZZ_SECONDS:-15}"

# --- iceoryx2 leftovers ------------------------------------------------------------------
step "no iceoryx2 files left by the tests"
leftovers=$(ls /dev/shm 2>/dev/null | grep '^ecoself_t' || true)
if [[ -n "$leftovers" ]]; then
  echo "tests left shared memory behind:" >&2
  echo "$leftovers" >&2
  exit 1
fi

step "all tests passed"
