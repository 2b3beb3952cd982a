#!/bin/sh
# Run the test suite in ./.venv, creating it and installing ".[all]" first if needed.
# Arguments go to pytest:  scripts/test.sh -x -q tests/test_protocol.py
# .ci/run calls exactly this script. Exit status: pytest's (non-zero when a test fails).
. "$(dirname "$0")/venv.sh"
exec "$VENV_PY" -m pytest "$@"
