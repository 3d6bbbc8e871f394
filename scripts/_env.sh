# Shared set-up for scripts/test and scripts/demo (sourced, not run).
VENV="${GCS_SWARM_VENV:-$PWD/.venv}"
PYTHON="${PYTHON:-python3}"

ensure_venv() {
    local stamp="$VENV/.installed-$(sha1sum pyproject.toml | cut -c1-12)"
    if [ ! -x "$VENV/bin/python" ]; then
        "$PYTHON" -m venv "$VENV"
    fi
    if [ ! -f "$stamp" ]; then
        "$VENV/bin/python" -m pip install --quiet --upgrade pip
        "$VENV/bin/python" -m pip install --quiet -e ".[dev]"
        # the real MAVProxy of the --out tests, headless: without its GUI's vtk and opencv
        "$VENV/bin/python" -m pip install --quiet --no-deps "MAVProxy>=1.8"
        rm -f "$VENV"/.installed-*
        touch "$stamp"
    fi
    # numba compiles the per-tick loops once per machine (cached under __pycache__): here, not
    # in the first flight of every test worker at once (a no-op when the cache is current)
    "$VENV/bin/python" -c "from gcs_swarm.compiled import warm_up; warm_up()
from gcs_swarm.flightlog.rows_text import warm_up as rows; rows()"
}

ensure_mosquitto() {
    if command -v mosquitto >/dev/null 2>&1 || [ -x /usr/sbin/mosquitto ]; then
        return 0
    fi
    if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
        (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq mosquitto) >/dev/null 2>&1 || return 1
        return 0
    fi
    return 1
}

ensure_chromium() {
    # Debian's headless browser and its driver, for the web view's browser tests (never a
    # downloaded browser build)
    if [ -x /usr/bin/chromium ] && [ -x /usr/bin/chromedriver ]; then
        return 0
    fi
    if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
        (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver) >/dev/null 2>&1 || return 1
        return 0
    fi
    return 1
}
