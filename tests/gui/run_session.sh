#!/bin/bash
# Run tests/gui/workflow_session.py in the real Blender 4.3 (Debian trixie chroot, Xvfb).
#
#   tests/gui/run_session.sh OUT_DIR [ZIP]
#   SESSION=rig_session.py tests/gui/run_session.sh OUT_DIR [ZIP]   (the second pass, issue 24)
#
# Installs ZIP (default: dist/...-py313-linux_x64.zip, built by
# `./dev build --platform linux-x64 --python 3.13`) into a fresh Blender user folder with
# `blender --command extension install-file`, then runs the session with the extension enabled.
# Needs root and the chroot of /work/shared/tools/real-blender (setup.sh). OUT_DIR gets the
# screenshots, session.json and log.txt.  Exit code: the session's (0 = every check passed).
set -u -o pipefail
HERE=$(cd "$(dirname "$0")" && pwd)
REPO=$(cd "$HERE/../.." && pwd)
OUT=$(mkdir -p "$1" && cd "$1" && pwd)
ZIP=${2:-$REPO/dist/complex_wrinkle_fields-0.1.0-py313-linux_x64.zip}
RUN=${REAL_BLENDER_RUN:-/work/shared/tools/real-blender/run.sh}
USERDIR=$(mktemp -d /tmp/cwf-gui-user.XXXXXX)
trap 'rm -rf "$USERDIR"' EXIT
export BLENDER_USER_RESOURCES=$USERDIR
export BIND="$REPO:$OUT:$(dirname "$ZIP")"
"$RUN" --factory-startup --command extension install-file -r user_default -e "$ZIP" >"$OUT/install.txt" 2>&1 \
    || { cat "$OUT/install.txt"; exit 125; }
GUI=1 TIMEOUT=${TIMEOUT:-1500} "$RUN" --factory-startup --enable-event-simulate --python-exit-code 3 \
    --addons bl_ext.user_default.complex_wrinkle_fields --python "$HERE/${SESSION:-workflow_session.py}" -- "$OUT" \
    >"$OUT/log.txt" 2>&1
rc=$?
grep -E "CWF_GUI: (FAIL|rc)|Traceback" "$OUT/log.txt" | head -40
echo "session rc $rc, log $OUT/log.txt"
exit $rc
