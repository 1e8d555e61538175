#!/usr/bin/env bash
# A one-node Slurm cluster on this machine, from Debian's packages (for `launcher=slurm` tests).
#
#   scripts/slurm-local.sh up       install slurmctld/slurmd/slurm-client/munge if missing, write
#                                   /etc/slurm/slurm.conf, start munged, slurmctld, slurmd and wait
#                                   until the node is idle (re-runnable: up twice = fine)
#   scripts/slurm-local.sh down     stop what `up` started; remove the state folder and the
#                                   slurm.conf it wrote (the packages and the munge key stay)
#   scripts/slurm-local.sh status   daemons, sinfo, squeue
#
# One node (this host, its real CPU count and memory), one partition `local`, no accounting
# (sacct does not work: cnfctl then reads job states from squeue), ProctrackType=proctrack/linuxproc
# (no cgroups needed). Daemons run as root without systemd. State, logs and pid files live in
# $CNFCTL_SLURM_STATE (default /var/lib/cnfctl-slurm); slurmctld.log and slurmd.log are there.
# Needs root (it is meant for a throw-away machine or container, not for a real cluster).
set -euo pipefail

STATE=${CNFCTL_SLURM_STATE:-/var/lib/cnfctl-slurm}
CONF=/etc/slurm/slurm.conf
MARK="# written by cnfctl scripts/slurm-local.sh"
PACKAGES=(slurmctld slurmd slurm-client munge)

log() { echo "slurm-local: $*" >&2; }
die() { log "error: $*"; exit 1; }

alive() {  # alive PIDFILE: the pid in it is a running process
    [[ -s $1 ]] && kill -0 "$(cat "$1")" 2>/dev/null
}

stop_pidfile() {  # stop_pidfile NAME PIDFILE
    local name=$1 file=$2 pid i
    if alive "$file"; then
        pid=$(cat "$file")
        kill "$pid" 2>/dev/null || true
        for i in $(seq 50); do kill -0 "$pid" 2>/dev/null || break; sleep 0.2; done
        if kill -0 "$pid" 2>/dev/null; then
            log "$name (pid $pid) ignored SIGTERM for 10 s; SIGKILL"
            kill -9 "$pid" 2>/dev/null || true
        fi
        log "stopped $name (pid $pid)"
    fi
    rm -f "$file"
}

install_packages() {
    local missing=() p
    for p in "${PACKAGES[@]}"; do
        dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
    done
    if ((${#missing[@]})); then
        command -v apt-get >/dev/null || die "packages ${missing[*]} are missing and there is no apt-get"
        log "installing ${missing[*]} (apt-get)"
        apt-get update -qq
        # the packages' init scripts cannot start anything here (no systemd); we start the daemons
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
    fi
}

write_conf() {  # slurm.conf for this host; returns 0 if it changed
    local host cpus mem new
    host=$(hostname -s)
    # slurmd -C prints this host as Slurm sees it: CPUs, Sockets, Cores, Threads, RealMemory (MB)
    read -r cpus mem < <(slurmd -C | awk '/^NodeName/ {
        for (i = 1; i <= NF; i++) { split($i, kv, "="); v[kv[1]] = kv[2] }
        print v["CPUs"], v["RealMemory"] }')
    [[ -n ${cpus:-} && -n ${mem:-} ]] || die "slurmd -C did not report CPUs and RealMemory"
    new=$(cat <<EOF
$MARK (one node, no accounting); \`scripts/slurm-local.sh down\` removes it
ClusterName=cnfctl-local
SlurmctldHost=$host(127.0.0.1)
SlurmUser=root
AuthType=auth/munge
StateSaveLocation=$STATE/ctld
SlurmdSpoolDir=$STATE/d
SlurmctldPidFile=$STATE/slurmctld.pid
SlurmdPidFile=$STATE/slurmd.pid
SlurmctldLogFile=$STATE/slurmctld.log
SlurmdLogFile=$STATE/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
JobCompType=jobcomp/none
MpiDefault=none
ReturnToService=2
KillWait=30
NodeName=$host NodeAddr=127.0.0.1 CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=local Nodes=$host Default=YES MaxTime=INFINITE State=UP
EOF
)
    if [[ -e $CONF ]] && ! grep -qF "$MARK" "$CONF"; then
        die "$CONF exists and was not written by this script (a real cluster's?); not touching it"
    fi
    mkdir -p "$(dirname "$CONF")"
    if [[ -e $CONF && "$(cat "$CONF")" == "$new" ]]; then
        return 1
    fi
    printf '%s\n' "$new" > "$CONF"
    log "wrote $CONF ($host: $cpus CPUs, $mem MB)"
    return 0
}

start_munge() {
    if munge -n 2>/dev/null | unmunge >/dev/null 2>&1; then
        return  # a munged is already running (ours from an earlier `up`, or the system's)
    fi
    [[ -s /etc/munge/munge.key ]] || { log "creating /etc/munge/munge.key"; mungekey --create; }
    chown munge:munge /etc/munge/munge.key && chmod 400 /etc/munge/munge.key
    install -d -o munge -g munge -m 755 /run/munge
    install -d -o munge -g munge -m 700 /var/lib/munge /var/log/munge
    install -d -o munge -g munge -m 755 "$STATE/munge"
    runuser -u munge -- /usr/sbin/munged --pid-file="$STATE/munge/munged.pid"
    local i
    for i in $(seq 50); do
        munge -n 2>/dev/null | unmunge >/dev/null 2>&1 && { log "started munged"; return; }
        sleep 0.2
    done
    die "munged did not come up (see /var/log/munge/munged.log)"
}

wait_idle() {
    local host i st
    host=$(hostname -s)
    for i in $(seq 120); do
        st=$(sinfo -h -N -n "$host" -o %T 2>/dev/null | head -1 || true)
        case $st in
            idle|mixed|allocated|completing) log "node $host is $st"; return 0 ;;
            down*|drain*|drained*)  # e.g. after a restart: put it back in service
                scontrol update NodeName="$host" State=RESUME 2>/dev/null || true ;;
        esac
        sleep 0.5
    done
    log "node $host did not become idle in 60 s (state: ${st:-none}); logs: $STATE/slurm*.log"
    sinfo -N -l >&2 || true
    return 1
}

up() {
    [[ $(id -u) == 0 ]] || die "needs root (it installs packages and starts daemons)"
    install_packages
    mkdir -p "$STATE/ctld" "$STATE/d"
    local changed=0
    write_conf && changed=1
    start_munge
    if ((changed)); then  # a new configuration: restart what runs with the old one
        stop_pidfile slurmd "$STATE/slurmd.pid"
        stop_pidfile slurmctld "$STATE/slurmctld.pid"
    fi
    if ! alive "$STATE/slurmctld.pid"; then
        slurmctld -i  # -i: ignore state it cannot recover (a fresh or changed cluster)
        log "started slurmctld"
    fi
    if ! alive "$STATE/slurmd.pid"; then
        slurmd
        log "started slurmd"
    fi
    wait_idle
    sinfo
}

down() {
    [[ $(id -u) == 0 ]] || die "needs root"
    if [[ -e $CONF ]] && grep -qF "$MARK" "$CONF" && alive "$STATE/slurmctld.pid"; then
        # cancel what is still queued or running so that no job step outlives the cluster
        squeue -h -o %A 2>/dev/null | sort -u | xargs -r scancel 2>/dev/null || true
    fi
    stop_pidfile slurmd "$STATE/slurmd.pid"
    stop_pidfile slurmctld "$STATE/slurmctld.pid"
    stop_pidfile munged "$STATE/munge/munged.pid"  # only a munged that `up` started has this pid file
    if [[ -e $CONF ]] && grep -qF "$MARK" "$CONF"; then
        rm -f "$CONF"
        log "removed $CONF"
    fi
    rm -rf "$STATE"
    log "down (packages left installed)"
}

status() {
    local name
    for name in munge/munged slurmctld slurmd; do
        if alive "$STATE/$name.pid"; then
            echo "${name#munge/}: running (pid $(cat "$STATE/$name.pid"))"
        else
            echo "${name#munge/}: not running"
        fi
    done
    if [[ -e $CONF ]] && command -v sinfo >/dev/null && alive "$STATE/slurmctld.pid"; then
        sinfo
        squeue
    fi
}

case ${1:-} in
    up) up ;;
    down) down ;;
    status) status ;;
    *) echo "usage: $0 up|down|status" >&2; exit 2 ;;
esac
