# Set-up shared by scripts/demo.sh and scripts/test.sh (POSIX sh; sourced, not run).
#
# Makes sure ./.venv exists and holds this checkout installed with every extra
# (`pip install -e ".[all]"`), then puts .venv/bin first on PATH. The install is
# skipped when .venv/.softnash-setup holds the sha256 of the current pyproject.toml
# (and the checkout has not moved), so a second call costs a fraction of a second.
# Each failure a new user can meet (no or too old python3, no venv/ensurepip module,
# no network to the package index) ends with one line "Error: ..." saying what to
# install or do.
#
# PYTHON=/path/to/python3.X picks the interpreter that creates .venv (default python3).

SOFTNASH_MIN_PYTHON=3.11   # = requires-python in pyproject.toml (a test checks they agree)

die() {
    printf 'Error: %s\n' "$*" >&2
    exit 1
}

cd "$(dirname "$0")/.." && [ -f scripts/venv.sh ] && [ -f pyproject.toml ] ||
    die "run scripts/demo.sh or scripts/test.sh of a softnash-study checkout (scripts/venv.sh is only sourced by them)"
VENV=.venv
VENV_PY=$VENV/bin/python
STAMP=$VENV/.softnash-setup
LOCK=.venv-setup.lock
PY=${PYTHON:-python3}

# The X.Y.Z version of interpreter $1, or nothing if it does not run.
py_version() {
    _v=$("$1" -c 'import sys; print("%d.%d.%d" % sys.version_info[:3])' 2>/dev/null)
    case $_v in
        [0-9]*.[0-9]*.[0-9]*) printf '%s\n' "$_v" ;;
    esac
}

# True if version $1 (X.Y.Z) is at least SOFTNASH_MIN_PYTHON.
py_new_enough() {
    set -- "${1%%.*}" "$(printf '%s' "$1" | cut -d. -f2)" \
        "${SOFTNASH_MIN_PYTHON%%.*}" "${SOFTNASH_MIN_PYTHON#*.}"
    [ "$1" -gt "$3" ] || { [ "$1" -eq "$3" ] && [ "$2" -ge "$4" ]; }
}

# What the stamp must hold: the hash of pyproject.toml, the extras installed and the
# checkout's folder (an editable install points at it: a moved checkout is reinstalled).
wanted_stamp() {
    "$VENV_PY" -c 'import hashlib, os; print("sha256=" + hashlib.sha256(open("pyproject.toml", "rb").read()).hexdigest() + " extras=all root=" + os.getcwd())' 2>/dev/null
}

up_to_date() {
    [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$(wanted_stamp)" ]
}

# One set-up at a time: wait for another one (scripts/demo.sh and scripts/test.sh
# started together) instead of installing twice into the same .venv.
take_lock() {
    said=
    while ! mkdir "$LOCK" 2>/dev/null; do
        pid=$(cat "$LOCK/pid" 2>/dev/null)
        [ -n "$pid" ] || { sleep 1; pid=$(cat "$LOCK/pid" 2>/dev/null); }   # just taken: its pid comes next
        if [ -n "$pid" ] && kill -0 "$pid" 2>/dev/null; then
            [ -n "$said" ] || echo "Waiting for another set-up of .venv (process $pid) to finish..." >&2
            said=1
            sleep 2
        else
            rm -rf "$LOCK"   # left behind by a set-up that was killed
        fi
    done
    echo $$ >"$LOCK/pid"
    trap 'rm -rf "$LOCK"' EXIT
    trap 'exit 130' INT
    trap 'exit 143' TERM
}

release_lock() {
    rm -rf "$LOCK"
    trap - EXIT INT TERM
}

create_venv() {
    command -v "$PY" >/dev/null 2>&1 ||
        die "$PY not found: install Python $SOFTNASH_MIN_PYTHON or newer (Debian/Ubuntu: sudo apt install python3 python3-venv), or run with PYTHON=/path/to/python3"
    v=$(py_version "$PY")
    [ -n "$v" ] || die "$PY does not run: install Python $SOFTNASH_MIN_PYTHON or newer, or run with PYTHON=/path/to/python3"
    py_new_enough "$v" ||
        die "$PY is Python $v; softnash-study needs Python $SOFTNASH_MIN_PYTHON or newer: install one and run with PYTHON=python$SOFTNASH_MIN_PYTHON (or newer)"
    mm=$(printf '%s' "$v" | cut -d. -f1,2)
    venv_hint="install the venv module (Debian/Ubuntu: sudo apt install python$mm-venv), then run this again"
    "$PY" -c 'import venv, ensurepip' 2>/dev/null ||
        die "$PY (Python $v) cannot create a virtual environment, its venv/ensurepip module is missing: $venv_hint"
    echo "Creating .venv with $PY (Python $v)..." >&2
    if ! out=$("$PY" -m venv "$VENV" 2>&1); then
        rm -rf "$VENV"
        last=$(printf '%s\n' "$out" | grep -v '^[[:space:]]*$' | tail -n 1)
        last=${last#Error: }
        die "'$PY -m venv' failed ($last): $venv_hint"
    fi
}

install_project() {
    log=$VENV/pip-install.log
    rm -f "$STAMP"
    echo "Installing softnash-study with all extras into .venv (pip install -e \".[all]\"; again only when pyproject.toml changes; log: $log)..." >&2
    start=$(date +%s)
    if ! PIP_USER=0 "$VENV_PY" -m pip install -e ".[all]" >"$log" 2>&1; then
        if grep -q -E 'NewConnectionError|ConnectTimeoutError|ReadTimeoutError|Connection refused|Network is unreachable|Temporary failure in name resolution|Name or service not known|ProxyError|SSLError|Max retries exceeded' "$log"; then
            die "pip could not reach the package index (${PIP_INDEX_URL:-https://pypi.org/simple}): connect to the network (or set HTTPS_PROXY or PIP_INDEX_URL), then run this again"
        fi
        tail -n 15 "$log" >&2
        die "pip install -e \".[all]\" failed (last lines above; all of it in $log)"
    fi
    wanted_stamp >"$STAMP"
    echo "Installed in $(($(date +%s) - start)) s." >&2
}

setup_venv() {
    up_to_date && return 0
    take_lock
    if ! up_to_date; then   # another set-up may have just finished it
        [ -e "$VENV" ] || create_venv
        v=$(py_version "$VENV_PY")
        [ -n "$v" ] || die "$VENV exists but its python does not run (made by a python that has gone?): remove it (rm -rf $VENV) and run this again"
        py_new_enough "$v" || die "$VENV has Python $v, softnash-study needs $SOFTNASH_MIN_PYTHON or newer: remove it (rm -rf $VENV) and run this again"
        "$VENV_PY" -m pip --version >/dev/null 2>&1 || die "$VENV has no pip (made without ensurepip?): remove it (rm -rf $VENV) and run this again"
        install_project
    fi
    release_lock
}

setup_venv
VIRTUAL_ENV=$(pwd)/$VENV
PATH=$VIRTUAL_ENV/bin:$PATH
export VIRTUAL_ENV PATH
unset PYTHONHOME
