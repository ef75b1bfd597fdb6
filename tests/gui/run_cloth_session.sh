#!/usr/bin/env bash
# Build this worktree's extension (the Python 3.13 linux zip, tools/build_extension.py), install it
# into a throw-away Blender user folder of the real Blender 4.3 (the chroot of
# /work/shared/tools/real-blender, needs root) and run tests/gui/cloth_session.py in its full UI
# under Xvfb.  Usage: tests/gui/run_cloth_session.sh OUT_DIR [N]   (OUT_DIR: absolute, not /tmp itself)
# SESSION=stack_session.py runs another session of tests/gui/ the same way (run_stack_session.sh).
# Environment: REAL_BLENDER (the run.sh, default /work/shared/tools/real-blender/run.sh),
# CWF_WHEELS (wheel download cache, default /tmp/cwf-gui-wheels), TIMEOUT (default 1500 s),
# XVFB_SCREEN (default 1600x1300x24).
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
OUT="${1:?usage: run_cloth_session.sh OUT_DIR [N]}"
N="${2:-40}"
RUN="${REAL_BLENDER:-/work/shared/tools/real-blender/run.sh}"
WHEELS="${CWF_WHEELS:-/tmp/cwf-gui-wheels}"
mkdir -p "$OUT" "$WHEELS"
OUT="$(cd "$OUT" && pwd -P)"
USERDIR="$OUT/blender-user"
rm -rf "$USERDIR" "$OUT/dist"
"$REPO/.venv/bin/python" "$REPO/tools/build_extension.py" --platform linux-x64 --python 3.13 \
    --wheels-dir "$WHEELS" --dist "$OUT/dist"
ZIP="$(ls "$OUT"/dist/complex_wrinkle_fields-*-py313-linux_x64.zip)"
export BIND="$OUT:$REPO" BLENDER_USER_RESOURCES="$USERDIR"
TIMEOUT=300 "$RUN" --command extension install-file -r user_default -e "$ZIP"
echo "load before: $(cat /proc/loadavg); yardstick Y = $("$REPO/.venv/bin/python" /work/shared/tools/yardstick.py) s"
start=$(date +%s)
rc=0
XVFB_SCREEN="${XVFB_SCREEN:-1600x1300x24}" GUI=1 TIMEOUT="${TIMEOUT:-1500}" "$RUN" --factory-startup --enable-event-simulate --python-exit-code 3 \
    --addons bl_ext.user_default.complex_wrinkle_fields \
    --python "$REPO/tests/gui/${SESSION:-cloth_session.py}" -- "$OUT" "$N" || rc=$?
echo "session: exit $rc after $(( $(date +%s) - start )) s"
echo "load after: $(cat /proc/loadavg); yardstick Y = $("$REPO/.venv/bin/python" /work/shared/tools/yardstick.py) s"
rm -rf "$USERDIR"
exit "$rc"
