#!/usr/bin/env bash
# A whole "cluster" on this one machine, for trying and testing the cluster path:
# a single-node Slurm (munge, slurmctld, slurmd), PostgreSQL, and an MLflow tracking server on that
# PostgreSQL with proxied artifacts. Everything binds to 127.0.0.1; state, logs and pid files live in
# ONE scratch folder, ${NDF2HF_CLUSTER_DIR:-/tmp/ndf2hf-cluster}.
#
#   scripts/local_cluster.sh up       # install what is missing (apt-get, pip), start what is not running;
#                                     #   last line: MLFLOW_TRACKING_URI=http://127.0.0.1:PORT
#   scripts/local_cluster.sh status   # MLFLOW_TRACKING_URI=..., BACKEND_STORE_URI=postgresql://...,
#                                     #   one line per service; exit 0 when all run, 3 otherwise
#   scripts/local_cluster.sh down     # stop what `up` started, by the pids in DIR/pids (nothing else)
#   scripts/local_cluster.sh install  # only install what is missing (CI does this before the tests)
#
# Then:
#   python -m pipelines.synthesize -m hydra/launcher=slurm hydra.launcher.partition=debug \
#          mlflow.tracking_uri=http://127.0.0.1:PORT seed=0,1,2,3
#
# Needs root (slurmd runs as root, apt-get). Environment:
#   NDF2HF_CLUSTER_DIR   the scratch folder (default /tmp/ndf2hf-cluster)
#   PYTHON               interpreter for the MLflow server (default <project>/.venv/bin/python, else python3);
#                        its environment needs the PostgreSQL driver: pip install -e '.[cluster]'
#                        (`up` installs psycopg[binary] into it when missing)
#   MLFLOW_WORKERS       server workers (default 2)
#   NDF2HF_CLUSTER_NO_INSTALL=1   never run apt-get or pip (fail with a message instead)
#
# Outside the scratch folder `up` writes only:
#   /etc/slurm/slurm.conf and /etc/slurm/cgroup.conf: symlinks to the folder's files, so that sbatch,
#     squeue, scancel (and submitit) find this cluster without SLURM_CONF; made only when absent or
#     already ours, removed by `down`.
#   /usr/local/bin/sacct: a wrapper around /usr/bin/sacct. This cluster has no accounting database
#     (no slurmdbd), so the real sacct fails; submitit polls job states with sacct, and would warn at
#     every poll and never see a cancelled array task end. The wrapper answers the same columns from
#     slurmctld's memory (`squeue --states=all`, finished jobs kept MinJobAge=1 day) whenever the real
#     sacct says accounting is disabled, else it is the real sacct. Removed by `down`.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
DIR="${NDF2HF_CLUSTER_DIR:-/tmp/ndf2hf-cluster}"
WORKERS="${MLFLOW_WORKERS:-2}"
HOST=127.0.0.1
MARK="ndf2hf local_cluster.sh"
SACCT_SHIM=/usr/local/bin/sacct

die() { echo "local_cluster.sh: error: $*" >&2; exit 2; }
say() { echo "local_cluster.sh: $*" >&2; }

if [[ -n "${PYTHON:-}" ]]; then PY="$PYTHON"
elif [[ -x "$ROOT/.venv/bin/python" ]]; then PY="$ROOT/.venv/bin/python"
else PY="python3"; fi

mkdir -p "$DIR"
DIR="$(cd "$DIR" && pwd)"
PIDS="$DIR/pids"; LOGS="$DIR/logs"
PORTS_FILE="$DIR/ports.env"

# --- helpers ----------------------------------------------------------------------------------------
# alive NAME: the pid in PIDS/NAME.pid runs a process whose command line contains NAME's program
prog_of() { case "$1" in mlflow) echo "mlflow";; postgres) echo "postgres";; *) echo "$1";; esac; }
pid_of() { [[ -s "$PIDS/$1.pid" ]] && head -n1 "$PIDS/$1.pid" | tr -dc '0-9'; }
alive() {
    local pid; pid="$(pid_of "$1" || true)"
    [[ -n "$pid" && -r "/proc/$pid/cmdline" ]] && tr '\0' ' ' < "/proc/$pid/cmdline" | grep -q -- "$(prog_of "$1")"
}
free_port() {
    "$PY" - <<'EOF' 2>/dev/null || python3 -c 'import socket;s=socket.socket();s.bind(("127.0.0.1",0));print(s.getsockname()[1])'
import socket
s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])
EOF
}
port_busy() { (exec 3<>"/dev/tcp/$HOST/$1") 2>/dev/null; }
wait_for() {  # wait_for SECONDS DESCRIPTION CMD...: retry CMD until it succeeds
    local t="$1" what="$2"; shift 2
    local end=$((SECONDS + t))
    until "$@" >/dev/null 2>&1; do
        (( SECONDS < end )) || { say "$what did not come up within ${t}s; see $LOGS"; return 1; }
        sleep 0.3
    done
}
pg_bin() { ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -V | tail -n1; }

load_ports() {
    if [[ -s "$PORTS_FILE" ]]; then . "$PORTS_FILE"; fi
    : "${SLURMCTLD_PORT:=}" "${SLURMD_PORT:=}" "${PG_PORT:=}" "${MLFLOW_PORT:=}"
}
save_ports() {
    cat > "$PORTS_FILE" <<EOF
SLURMCTLD_PORT=$SLURMCTLD_PORT
SLURMD_PORT=$SLURMD_PORT
PG_PORT=$PG_PORT
MLFLOW_PORT=$MLFLOW_PORT
EOF
}
backend_uri() { echo "postgresql://mlflow@$HOST:$PG_PORT/mlflow"; }

# --- install ----------------------------------------------------------------------------------------
install_missing() {
    local need=()
    command -v munged >/dev/null || need+=(munge)
    { command -v slurmctld && command -v slurmd && command -v sbatch; } >/dev/null || need+=(slurm-wlm)
    [[ -n "$(pg_bin)" ]] || need+=(postgresql)
    if (( ${#need[@]} )); then
        [[ "${NDF2HF_CLUSTER_NO_INSTALL:-0}" != 1 ]] || die "missing Debian packages: ${need[*]}"
        command -v apt-get >/dev/null || die "missing ${need[*]} and no apt-get to install them"
        say "installing ${need[*]} (apt-get)"
        export DEBIAN_FRONTEND=noninteractive
        apt-get install -y -qq "${need[@]}" >"$LOGS/apt.log" 2>&1 \
            || { apt-get update -qq >>"$LOGS/apt.log" 2>&1 && apt-get install -y -qq "${need[@]}" >>"$LOGS/apt.log" 2>&1; } \
            || die "apt-get install ${need[*]} failed; see $LOGS/apt.log"
    fi
    if ! "$PY" -c "import psycopg" 2>/dev/null && ! "$PY" -c "import psycopg2" 2>/dev/null; then
        [[ "${NDF2HF_CLUSTER_NO_INSTALL:-0}" != 1 ]] || die "$PY has no PostgreSQL driver: $PY -m pip install -e '$ROOT[cluster]'"
        say "installing psycopg[binary] into $PY's environment (the 'cluster' extra)"
        "$PY" -m pip install -q 'psycopg[binary]>=3.1' >"$LOGS/pip.log" 2>&1 || die "pip install failed; see $LOGS/pip.log"
    fi
    "$PY" -c "import mlflow" 2>/dev/null || die "$PY has no mlflow: set PYTHON to the project's venv python"
}

# --- munge ------------------------------------------------------------------------------------------
start_munge() {
    alive munged && return 0
    mkdir -p "$DIR/munge"; chmod 700 "$DIR/munge"
    if [[ ! -s "$DIR/munge/munge.key" ]]; then
        dd if=/dev/urandom of="$DIR/munge/munge.key" bs=1024 count=1 status=none
        chmod 400 "$DIR/munge/munge.key"
    fi
    rm -f "$DIR/munge/munge.socket" "$DIR/munge/munge.socket.lock"
    munged --force --key-file="$DIR/munge/munge.key" --socket="$DIR/munge/munge.socket" \
        --pid-file="$PIDS/munged.pid" --log-file="$LOGS/munged.log" --seed-file="$DIR/munge/munge.seed" \
        || die "munged did not start; see $LOGS/munged.log"
    wait_for 10 munged test -S "$DIR/munge/munge.socket"
}

# --- slurm ------------------------------------------------------------------------------------------
link_conf() {  # link_conf NAME [check]: /etc/slurm/NAME -> DIR/slurm/NAME, unless someone else's file is there
    local dst="/etc/slurm/$1" src="$DIR/slurm/$1" check="${2:-}"
    mkdir -p /etc/slurm
    if [[ -L "$dst" && "$(readlink "$dst")" == "$src" ]]; then return 0; fi
    if [[ -n "$check" && ! -e "$dst" && ! -L "$dst" ]]; then return 0; fi
    if [[ -e "$dst" || -L "$dst" ]]; then
        if [[ -L "$dst" && "$(readlink "$dst")" == */slurm/"$1" ]] && grep -q "$MARK" "$dst" 2>/dev/null; then
            local other; other="$(dirname "$(dirname "$(readlink "$dst")")")"
            local opid; opid="$(head -n1 "$other/pids/slurmctld.pid" 2>/dev/null | tr -dc '0-9' || true)"
            if [[ -n "$opid" && -r "/proc/$opid/cmdline" ]] && tr '\0' ' ' < "/proc/$opid/cmdline" | grep -q slurmctld; then
                die "another local cluster runs in $other: NDF2HF_CLUSTER_DIR=$other $0 down (or use it)"
            fi
            [[ -n "$check" ]] || rm -f "$dst"  # an earlier local cluster of ours, in another folder, no longer running
        elif [[ -L "$dst" && ! -e "$dst" && "$(readlink "$dst")" == */slurm/"$1" ]]; then
            [[ -n "$check" ]] || rm -f "$dst"  # a dangling link of ours (its scratch folder was deleted)
        else
            die "$dst exists and is not ours; move it away, or use that cluster"
        fi
    fi
    [[ -n "$check" ]] || ln -s "$src" "$dst"
}
write_slurm_conf() {
    local node cpus mem
    node="$(hostname -s)"
    cpus="$(nproc)"
    mem="$(awk '/MemTotal/ {printf "%d", $2 / 1024 * 0.9}' /proc/meminfo)"
    mkdir -p "$DIR/slurm/state" "$DIR/slurm/spool"
    cat > "$DIR/slurm/slurm.conf" <<EOF
# $MARK: a single-node cluster on 127.0.0.1; state, spool and logs under $DIR
ClusterName=ndf2hf
SlurmctldHost=$node($HOST)
SlurmctldPort=$SLURMCTLD_PORT
SlurmdPort=$SLURMD_PORT
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
AuthInfo=socket=$DIR/munge/munge.socket
CredType=cred/munge
StateSaveLocation=$DIR/slurm/state
SlurmdSpoolDir=$DIR/slurm/spool
SlurmctldPidFile=$PIDS/slurmctld.pid
SlurmdPidFile=$PIDS/slurmd.pid
SlurmctldLogFile=$LOGS/slurmctld.log
SlurmdLogFile=$LOGS/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
SchedulerType=sched/backfill
MpiDefault=none
ReturnToService=2
# finished jobs stay in slurmctld's memory for a day: the sacct wrapper answers from there
MinJobAge=86400
MaxJobCount=200000
MaxArraySize=100001
KillWait=30
SlurmctldTimeout=30
SlurmdTimeout=60
NodeName=$node NodeAddr=$HOST CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=debug Nodes=$node Default=YES MaxTime=INFINITE State=UP
EOF
    cat > "$DIR/slurm/cgroup.conf" <<EOF
# $MARK
CgroupPlugin=autodetect
IgnoreSystemd=yes
EOF
    link_conf slurm.conf
    link_conf cgroup.conf
}
install_sacct_shim() {
    if [[ -e "$SACCT_SHIM" ]] && ! grep -q "$MARK" "$SACCT_SHIM"; then
        say "warning: $SACCT_SHIM exists and is not ours; left alone (submitit will warn at every poll)"
        return 0
    fi
    cat > "$SACCT_SHIM.tmp" <<'EOF'
#!/usr/bin/env bash
# MARK: sacct for a cluster without an accounting database.
# The real sacct when it works; when it says accounting storage is disabled, the columns
# JobID,State,NodeList that submitit asks for, from slurmctld's memory (squeue --states=all).
out="$(/usr/bin/sacct "$@" 2>&1)" && { printf '%s\n' "$out"; exit 0; }
case "$out" in
    *"accounting storage is disabled"*|*"Slurm accounting storage is disabled"*) ;;
    *) printf '%s\n' "$out" >&2; exit 1 ;;
esac
jobs=(); parsable=0; fields="JobID,State,NodeList"
while [[ $# -gt 0 ]]; do
    case "$1" in
        -j|--jobs) jobs+=("$2"); shift 2 ;;
        --jobs=*) jobs+=("${1#--jobs=}"); shift ;;
        -o|--format) fields="$2"; shift 2 ;;
        --format=*) fields="${1#--format=}"; shift ;;
        -p|--parsable|-P|--parsable2) parsable=1; shift ;;
        *) shift ;;
    esac
done
fmt=""
IFS=, read -ra cols <<< "$fields"
for c in "${cols[@]}"; do
    case "${c%%%*}" in
        JobID|JobId|jobid) f="%i" ;; State|state) f="%T" ;; NodeList|nodelist) f="%N" ;;
        JobName|jobname) f="%j" ;; Partition|partition) f="%P" ;; *) f="%i" ;;
    esac
    fmt="${fmt:+$fmt|}$f"
done
(IFS=,; echo "${cols[*]}") | tr ',' '|'
if [[ ${#jobs[@]} -gt 0 ]]; then
    squeue --states=all -h -r -o "$fmt" -j "$(IFS=,; echo "${jobs[*]}")" 2>/dev/null || true
else
    squeue --states=all -h -r -o "$fmt" 2>/dev/null || true
fi
EOF
    sed -i "s|^# MARK:|# $MARK:|" "$SACCT_SHIM.tmp"
    chmod 755 "$SACCT_SHIM.tmp"
    mv "$SACCT_SHIM.tmp" "$SACCT_SHIM"
}
start_slurm() {
    write_slurm_conf
    install_sacct_shim
    if ! alive slurmctld; then
        slurmctld -f "$DIR/slurm/slurm.conf" || die "slurmctld did not start; see $LOGS/slurmctld.log"
        wait_for 30 slurmctld scontrol ping
    fi
    if ! alive slurmd; then
        slurmd -f "$DIR/slurm/slurm.conf" || die "slurmd did not start; see $LOGS/slurmd.log"
    fi
    local node; node="$(hostname -s)"
    wait_for 60 "slurmd (node $node idle)" bash -c "sinfo -h -n $node -o %t | grep -qE '^(idle|mix|alloc)'"
}

# --- postgresql -------------------------------------------------------------------------------------
pg_as() { runuser -u postgres -- env PGPASSFILE="$DIR/pg/pgpass" "$@"; }
start_postgres() {
    alive postgres && return 0
    local bin; bin="$(pg_bin)"
    mkdir -p "$DIR/pg"
    chown postgres: "$DIR/pg"; chmod 700 "$DIR/pg"
    if [[ ! -s "$DIR/pg/password" ]]; then
        head -c 24 /dev/urandom | od -An -tx1 | tr -d ' \n' > "$DIR/pg/password"
    fi
    printf '%s:%s:*:mlflow:%s\n' "$HOST" "$PG_PORT" "$(cat "$DIR/pg/password")" > "$DIR/pg/pgpass"
    chown postgres: "$DIR/pg/password" "$DIR/pg/pgpass"; chmod 600 "$DIR/pg/password" "$DIR/pg/pgpass"
    if [[ ! -s "$DIR/pg/data/PG_VERSION" ]]; then
        pg_as "$bin/initdb" -D "$DIR/pg/data" -U mlflow --pwfile="$DIR/pg/password" --auth=scram-sha-256 \
            -E UTF8 >"$LOGS/initdb.log" 2>&1 || die "initdb failed; see $LOGS/initdb.log"
    fi
    : > "$LOGS/postgres.log"; chown postgres: "$LOGS/postgres.log"
    pg_as "$bin/pg_ctl" -D "$DIR/pg/data" -l "$LOGS/postgres.log" -w -t 60 \
        -o "-c listen_addresses=$HOST -p $PG_PORT -k $DIR/pg -c max_connections=200" start >/dev/null \
        || die "PostgreSQL did not start; see $LOGS/postgres.log"
    head -n1 "$DIR/pg/data/postmaster.pid" > "$PIDS/postgres.pid"
    if ! pg_as "$bin/psql" -h "$HOST" -p "$PG_PORT" -U mlflow -d postgres -tAc \
            "select 1 from pg_database where datname='mlflow'" | grep -q 1; then
        pg_as "$bin/createdb" -h "$HOST" -p "$PG_PORT" -U mlflow mlflow || die "createdb mlflow failed"
    fi
}

# --- mlflow -----------------------------------------------------------------------------------------
health() { "$PY" -c "import sys,urllib.request as u; u.build_opener(u.ProxyHandler({})).open(sys.argv[1]+'/health',timeout=2)" "http://$HOST:$MLFLOW_PORT"; }
start_mlflow() {
    alive mlflow && return 0
    mkdir -p "$DIR/mlflow"
    # the server gets the password from PGPASSFILE, never on its command line
    PGPASSFILE="$DIR/pg/pgpass" PYTHON="$PY" NO_PROXY="$HOST,localhost" no_proxy="$HOST,localhost" \
        setsid bash "$ROOT/scripts/tracking_server.sh" --host "$HOST" --port "$MLFLOW_PORT" \
        --workers "$WORKERS" --dir "$DIR/mlflow" --backend-store-uri "$(backend_uri)" \
        --artifacts-destination "$DIR/mlflow/artifacts" \
        </dev/null >"$LOGS/mlflow.log" 2>&1 &
    echo $! > "$PIDS/mlflow.pid"
    local end=$((SECONDS + 120))
    until health >/dev/null 2>&1; do
        alive mlflow || die "the MLflow server exited; see $LOGS/mlflow.log"
        (( SECONDS < end )) || die "the MLflow server did not answer within 120 s; see $LOGS/mlflow.log"
        sleep 0.5
    done
}

# --- commands ---------------------------------------------------------------------------------------
pick_ports() {
    load_ports
    # keep the ports of an earlier `up` (the store's URI stays the same) unless something else took them
    local v
    for v in SLURMCTLD_PORT SLURMD_PORT PG_PORT MLFLOW_PORT; do
        local name="${v%_PORT}"; name="$(echo "$name" | tr 'A-Z' 'a-z')"
        [[ "$name" == pg ]] && name=postgres
        if [[ -z "${!v}" ]] || { ! alive "$name" && port_busy "${!v}"; }; then
            printf -v "$v" '%s' "$(free_port)"
        fi
    done
    save_ports
}

cmd_up() {
    [[ "$(id -u)" == 0 ]] || die "run as root (slurmd runs as root; apt-get)"
    mkdir -p "$PIDS" "$LOGS"
    install_missing
    link_conf slurm.conf check  # before starting anything: is /etc/slurm free for us?
    pick_ports
    start_munge
    start_slurm
    start_postgres
    start_mlflow
    say "up: Slurm partition 'debug' on $(hostname -s), PostgreSQL on $HOST:$PG_PORT, MLflow on $HOST:$MLFLOW_PORT (folder $DIR)"
    echo "BACKEND_STORE_URI=$(backend_uri)"
    echo "MLFLOW_TRACKING_URI=http://$HOST:$MLFLOW_PORT"
}

cmd_status() {
    load_ports
    local ok=0 name
    for name in munged slurmctld slurmd postgres mlflow; do
        if alive "$name"; then echo "$name: running (pid $(pid_of "$name"))"; else echo "$name: stopped"; ok=3; fi
    done
    if [[ -n "$PG_PORT" ]]; then echo "BACKEND_STORE_URI=$(backend_uri)"; fi
    if [[ -n "$MLFLOW_PORT" ]]; then echo "MLFLOW_TRACKING_URI=http://$HOST:$MLFLOW_PORT"; fi
    return $ok
}

stop_pid() {  # stop_pid NAME [group]: TERM (the group if asked), wait, then KILL
    local name="$1" group="${2:-}" pid
    alive "$name" || { rm -f "$PIDS/$name.pid"; return 0; }
    pid="$(pid_of "$name")"
    if [[ -n "$group" ]]; then kill -TERM -- "-$pid" 2>/dev/null || kill -TERM "$pid" 2>/dev/null || true
    else kill -TERM "$pid" 2>/dev/null || true; fi
    local end=$((SECONDS + 20))
    while [[ -d "/proc/$pid" ]] && (( SECONDS < end )); do sleep 0.2; done
    if [[ -d "/proc/$pid" ]]; then
        if [[ -n "$group" ]]; then kill -KILL -- "-$pid" 2>/dev/null || true; else kill -KILL "$pid" 2>/dev/null || true; fi
    fi
    rm -f "$PIDS/$name.pid"
    say "stopped $name (pid $pid)"
}

cmd_down() {
    load_ports
    stop_pid mlflow group
    if alive postgres; then
        local bin pgpid; bin="$(pg_bin)"; pgpid="$(pid_of postgres)"
        pg_as "$bin/pg_ctl" -D "$DIR/pg/data" -m fast -w stop >/dev/null 2>&1 || true
        alive postgres || { rm -f "$PIDS/postgres.pid"; say "stopped postgres (pid $pgpid)"; }
    fi
    stop_pid postgres
    stop_pid slurmd
    stop_pid slurmctld
    stop_pid munged
    local f
    for f in slurm.conf cgroup.conf; do
        if [[ -L "/etc/slurm/$f" && "$(readlink "/etc/slurm/$f")" == "$DIR/slurm/$f" ]]; then rm -f "/etc/slurm/$f"; fi
    done
    if [[ -f "$SACCT_SHIM" ]] && grep -q "$MARK" "$SACCT_SHIM"; then rm -f "$SACCT_SHIM"; fi
    say "down (state and logs kept in $DIR)"
}

case "${1:-}" in
    up) cmd_up ;;
    install) [[ "$(id -u)" == 0 ]] || die "run as root (apt-get)"; mkdir -p "$PIDS" "$LOGS"; install_missing ;;
    down) cmd_down ;;
    status) cmd_status ;;
    -h|--help|"") sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//'; [[ -n "${1:-}" ]] ;;
    *) die "unknown command $1 (up, down or status)" ;;
esac
