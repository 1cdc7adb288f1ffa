#!/usr/bin/env bash
# Creates target/py-venv with the official iceoryx2 Python bindings (same version as the Rust
# crate), the mcap reader, the Foxglove tests' WebSocket client (websockets) and ROS 2 decoder
# (mcap-ros2-support), for the ROS 2 tests (tests/tests/ros2.rs) eclipse-zenoh (the Rust zenoh
# crate's version: same wire protocol) and rosbags (ROS 2 message definitions, CDR and type
# hashes), and this client in editable mode. CI calls it; the Python tests in
# tests/tests/python_client.rs call it too. Idempotent: a venv that already has everything is
# left alone. Fails loudly (exit != 0, message on stderr) on any error; exit 75 (EX_TEMPFAIL)
# means pip could not reach the package index, the one case the Rust tests skip for (unless
# FORMATION_REQUIRE_PYTHON=1, which CI sets).
set -euo pipefail
root="$(cd "$(dirname "$0")/../.." && pwd)"
venv="${FORMATION_PY_VENV:-$root/target/py-venv}"
py="$venv/bin/python"
want_iox=0.10.0 want_mcap=1.6.0
# tests/tests/foxglove.rs: a Foxglove WebSocket (foxglove.sdk.v1) client, and run.mcap's ROS 2 channels decoded.
want_websockets=17.4
want_mcap_ros2=0.6.0
# ROS 2 stand-ins (tests/tests/ros2.rs)
want_zenoh=1.10.2
want_rosbags=0.11.9

ready() {
  # From /, so that the check cannot import formation_client from the current directory.
  [[ -x $py ]] && (cd / && "$py" - "$want_iox" "$want_mcap" "$want_websockets" "$want_mcap_ros2" "$want_zenoh" "$want_rosbags") <<'PY' 2>/dev/null
import sys
from importlib.metadata import version
import formation_client  # noqa: F401
assert version("iceoryx2") == sys.argv[1] and version("mcap") == sys.argv[2]
assert version("websockets") == sys.argv[3]
assert version("mcap-ros2-support") == sys.argv[4]
assert version("eclipse-zenoh") == sys.argv[5]
assert version("rosbags") == sys.argv[6]
PY
}

if ready; then
  echo "setup-venv: $venv is ready"
  exit 0
fi
pins=("iceoryx2==$want_iox" "mcap==$want_mcap")
pins+=("websockets==$want_websockets")
pins+=("mcap-ros2-support==$want_mcap_ros2")
pins+=("eclipse-zenoh==$want_zenoh")
pins+=("rosbags==$want_rosbags")
echo "setup-venv: creating $venv (${pins[*]})" >&2
python3 -m venv "$venv" || { echo "setup-venv: FAILED: python3 -m venv $venv" >&2; exit 1; }
log="$venv/pip-install.log"
if ! "$py" -m pip install --disable-pip-version-check \
    "${pins[@]}" -e "$root/clients/python" >"$log" 2>&1; then
  cat "$log" >&2
  if grep -qE 'NewConnectionError|ConnectTimeout|Name or service not known|Temporary failure in name resolution|Network is unreachable|ProxyError|ConnectionResetError' "$log"; then
    echo "setup-venv: FAILED: pip cannot reach the package index (see above)" >&2
    exit 75
  fi
  echo "setup-venv: FAILED: pip could not install ${pins[*]}" >&2
  exit 1
fi
ready || { echo "setup-venv: FAILED: the venv does not import formation_client" >&2; exit 1; }
echo "setup-venv: $venv is ready"
