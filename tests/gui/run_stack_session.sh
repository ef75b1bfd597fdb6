#!/usr/bin/env bash
# Build and install this worktree's extension into the real Blender 4.3 (as run_cloth_session.sh)
# and run tests/gui/stack_session.py (a mirrored half cylinder: the Solve panel's stack line, the
# baked object's kept Mirror) in its full UI.  Usage: tests/gui/run_stack_session.sh OUT_DIR
# The screen is tall (1600x2000) so the sidebar shows the 4. Solve panel at its default width.
set -euo pipefail
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
SESSION=stack_session.py XVFB_SCREEN="${XVFB_SCREEN:-1600x2000x24}" TIMEOUT="${TIMEOUT:-900}" \
    exec "$HERE/run_cloth_session.sh" "${1:?usage: run_stack_session.sh OUT_DIR}"
