#!/usr/bin/env bash
# Install the test dependencies (into ./.venv) and run the whole test suite. Extra arguments go to pytest.
set -e
source "$(dirname "${BASH_SOURCE[0]}")/venv.sh"
cd "$ROOT"
exec python -m pytest "$@"
