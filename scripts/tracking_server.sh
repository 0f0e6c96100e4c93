#!/usr/bin/env bash
# A shared MLflow tracking server for ndf2hf runs. Binds to 127.0.0.1 unless told otherwise.
#
#   scripts/tracking_server.sh                  # sqlite + local artifacts in ./tracking-server/, port 5000
#   scripts/tracking_server.sh --port 5001 --dir /data/ndf2hf-tracking
#   scripts/tracking_server.sh --backend-store-uri postgresql://mlflow@db.example.org:5432/mlflow \
#                              --artifacts-destination s3://my-bucket/ndf2hf --workers 4
#   scripts/tracking_server.sh --dry-run        # print the command, start nothing
#
# Then log to it:   python -m pipelines.synthesize mlflow.tracking_uri=http://127.0.0.1:5000 ...
#           read:   python -m pipelines.report mlflow.tracking_uri=http://127.0.0.1:5000 report.out=report
#           browse: http://127.0.0.1:5000
#
# Options (each also settable by the environment variable in brackets):
#   --host H                   interface to bind [MLFLOW_HOST], default 127.0.0.1 (loopback only)
#   --port P                   [MLFLOW_PORT], default 5000
#   --workers N                server worker processes [MLFLOW_WORKERS], default 1; keep 1 on sqlite,
#                              raise it on PostgreSQL
#   --dir D                    folder for the default sqlite file and artifacts [NDF2HF_SERVER_DIR],
#                              default <project>/tracking-server
#   --backend-store-uri URI    runs, params, metrics [MLFLOW_BACKEND_STORE_URI], default
#                              sqlite:///<dir>/mlflow.db. PostgreSQL: postgresql://USER@HOST:5432/DB,
#                              needs `pip install psycopg2-binary` in the same venv; put the password
#                              in ~/.pgpass or PGPASSWORD rather than in the URI (visible in `ps`).
#   --artifacts-destination U  where the server stores artifacts [MLFLOW_ARTIFACTS_DESTINATION],
#                              default <dir>/artifacts; or s3://..., gs://..., ... (that client library
#                              must be installed). Clients upload through the server (--serve-artifacts),
#                              so they need no access of their own to the artifact store.
#   --allow-remote             required for a --host other than loopback. MLflow's server has no
#                              authentication by default: put it behind a VPN or an authenticating
#                              proxy, and see `mlflow server --help` (--allowed-hosts, --app-name).
#   --dry-run                  print the command and exit
#   -- ARGS                    passed on to `mlflow server` unchanged
#
# The server runs in the foreground (exec: its process id is this script's); Ctrl-C stops it. Started
# in the background, stop it by its process id: `kill -TERM -- -PID` if it leads its process group
# (setsid), else `kill -TERM PID`.
# PYTHON selects the interpreter (default <project>/.venv/bin/python, else python3 on PATH).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
HOST="${MLFLOW_HOST:-127.0.0.1}"
PORT="${MLFLOW_PORT:-5000}"
WORKERS="${MLFLOW_WORKERS:-1}"
DIR="${NDF2HF_SERVER_DIR:-$ROOT/tracking-server}"
BACKEND="${MLFLOW_BACKEND_STORE_URI:-}"
ARTIFACTS="${MLFLOW_ARTIFACTS_DESTINATION:-}"
ALLOW_REMOTE=0
DRY_RUN=0
EXTRA=()

die() { echo "tracking_server.sh: error: $*" >&2; exit 2; }

while [[ $# -gt 0 ]]; do
    case "$1" in
        --host) HOST="${2:?--host needs a value}"; shift 2 ;;
        --port) PORT="${2:?--port needs a value}"; shift 2 ;;
        --workers) WORKERS="${2:?--workers needs a value}"; shift 2 ;;
        --dir) DIR="${2:?--dir needs a value}"; shift 2 ;;
        --backend-store-uri) BACKEND="${2:?--backend-store-uri needs a value}"; shift 2 ;;
        --artifacts-destination) ARTIFACTS="${2:?--artifacts-destination needs a value}"; shift 2 ;;
        --allow-remote) ALLOW_REMOTE=1; shift ;;
        --dry-run) DRY_RUN=1; shift ;;
        -h|--help) sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//'; exit 0 ;;
        --) shift; EXTRA=("$@"); break ;;
        *) die "unknown option $1 (see --help)" ;;
    esac
done

case "$HOST" in
    127.0.0.1|localhost|::1) ;;
    *) [[ "$ALLOW_REMOTE" == 1 ]] || die "--host $HOST is not loopback; add --allow-remote if you mean it (no authentication by default)" ;;
esac
[[ "$PORT" =~ ^[0-9]+$ ]] && (( PORT >= 1 && PORT <= 65535 )) || die "--port must be 1..65535, got $PORT"
[[ "$WORKERS" =~ ^[1-9][0-9]*$ ]] || die "--workers must be a positive integer, got $WORKERS"

mkdir -p "$DIR"
DIR="$(cd "$DIR" && pwd)"
BACKEND="${BACKEND:-sqlite:///$DIR/mlflow.db}"
ARTIFACTS="${ARTIFACTS:-$DIR/artifacts}"
if [[ "$ARTIFACTS" != *://* ]]; then
    mkdir -p "$ARTIFACTS"
    ARTIFACTS="$(cd "$ARTIFACTS" && pwd)"
fi

if [[ -n "${PYTHON:-}" ]]; then
    PY="$PYTHON"
elif [[ -x "$ROOT/.venv/bin/python" ]]; then
    PY="$ROOT/.venv/bin/python"
else
    PY="python3"
fi

case "$BACKEND" in
    postgresql*|postgres:*)
        "$PY" -c "import psycopg2" 2>/dev/null || "$PY" -c "import psycopg" 2>/dev/null \
            || die "a PostgreSQL backend needs a driver: $PY -m pip install psycopg2-binary" ;;
    sqlite:*) [[ "$WORKERS" == 1 ]] || echo "tracking_server.sh: warning: several workers on one sqlite file; use PostgreSQL for that" >&2 ;;
esac

CMD=("$PY" -m mlflow server --host "$HOST" --port "$PORT" --workers "$WORKERS"
     --backend-store-uri "$BACKEND" --serve-artifacts --artifacts-destination "$ARTIFACTS"
     ${EXTRA[@]+"${EXTRA[@]}"})

# no background job runner, no usage telemetry
export MLFLOW_SERVER_ENABLE_JOB_EXECUTION="${MLFLOW_SERVER_ENABLE_JOB_EXECUTION:-false}"
export MLFLOW_DISABLE_TELEMETRY="${MLFLOW_DISABLE_TELEMETRY:-true}"

if [[ "$DRY_RUN" == 1 ]]; then
    printf '%q ' "${CMD[@]}"; echo
    exit 0
fi
SHOWN_BACKEND="$(printf '%s' "$BACKEND" | sed -E 's#//([^:/@]+):[^@]*@#//\1:***@#')"  # no password on screen
echo "tracking_server.sh: http://$HOST:$PORT  (backend $SHOWN_BACKEND, artifacts $ARTIFACTS)" >&2
exec "${CMD[@]}"
