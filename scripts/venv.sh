# Source me: creates ./.venv on first use and installs covblur's runtime and test dependencies
# (numpy, embreex, OpenEXR, bpy==5.0.1, pytest, hypothesis, matplotlib) from PyPI.
set -e
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PY="${PYTHON:-python3.11}"
command -v "$PY" >/dev/null 2>&1 || PY=python3
VENV="$ROOT/.venv"
STAMP="$VENV/.covblur-installed"
if [ ! -x "$VENV/bin/python" ]; then
    "$PY" -m venv "$VENV" || {
        echo "covblur: could not create a virtual environment with $PY." >&2
        echo "On Debian: apt-get install python3-venv (Python 3.11 is required)." >&2
        exit 1
    }
fi
if [ ! -f "$STAMP" ] || [ "$ROOT/pyproject.toml" -nt "$STAMP" ]; then
    "$VENV/bin/python" -m pip install --quiet --upgrade pip
    "$VENV/bin/python" -m pip install --quiet -e "$ROOT[dev]"
    touch "$STAMP"
fi
export PATH="$VENV/bin:$PATH"
