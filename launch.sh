#!/usr/bin/env bash
# Spawns a whole fleet from one scenario file: the recorder, one agent per robot, the plant.
#
#   ./launch.sh [SCENARIO] [--lockstep] [--out DIR] [--rate-hz R] [--run NAME]
#               [--prefix PREFIX] [--allow-violations] [--no-record] [--plant-timeout S]
#               [--only PARTS] [--bridge-listen EP]... [--bridge-connect EP]...
#               [--bridge-export LIST] [--bridge-import LIST] [--start-without I]...
#               [--pin] [--rt-priority P] [--verbose]
#
# Every option is checked before anything is built or started (exit 2, naming the option).
# --verbose: the plant prints every check of Theorem 1's assumptions with every agent's
# figures (by default: the failures and a one-line verdict).
#
# Time starts once every agent and the recorder are connected. The fleet stops cleanly at the
# end of the scenario, on Ctrl-C (SIGINT) or SIGTERM, when the plant fails, or when a process
# refuses its input (exit 2). An agent or the recorder dying mid-run is reported with the
# command that restarts it, and the fleet goes on without it. Any failure is named and makes
# the exit status non-zero. No process is left behind.
#
# A stop is ordered: the plant ends time, tells the agents and the recorder, prints its end
# report; the recorder writes every step the plant ran and summary.txt; then they leave.
# Stopped by a signal, launch.sh exits 128 + the signal: 130 after SIGINT, 143 after SIGTERM.
# A launch.sh started in the background of a script (`./launch.sh &`) ignores SIGINT, as every
# `&` child of a non-interactive shell does, and so does every process it starts: stop it with
# SIGTERM (`kill PID`), or start it under `set -m` (job control) to keep SIGINT.
#
# One fleet on two hosts: --only PARTS starts only part of the fleet on this host. PARTS is a
# comma list of plant, monitor and agents=I,J,... (ids 1..n; numbers after agents= are agent
# ids), e.g. --only plant,monitor,agents=1,2 on host A and --only agents=3,4 on host B. --only
# needs --run NAME, the same on both hosts. --bridge-listen EP / --bridge-connect EP (EP =
# tcp/ADDR:PORT, each repeatable) first start formation-bridge (label "bridge"), which joins
# this host's part of the fleet to the other hosts' over Zenoh; --bridge-export LIST and
# --bridge-import LIST (poses,commands,perturb,telemetry | all | none; default all) go to it,
# and it writes OUT/bridge.json when it stops. The bridge is stopped (SIGTERM, 1 s after the
# last local process ended) once this host's part has finished: with the plant, when the
# plant's run ends; without it, when the local agents have ended (at the last step, or after
# --plant-timeout S seconds without poses, passed to the agents, default 5). A bridge dying
# mid-run is reported with the command that restarts it and the fleet goes on: the remote
# robots are held, then stopped, until it is back. The plant waits for a recorder only if
# this host starts one.
#
# --start-without I (repeatable; real time only): starts no agent I and tells the plant not to
# wait for it: robot I starts stopped, out of the formation, and the others keep the formation
# among themselves; it joins when `formation-agent --id I --run RUN` is started by hand.
#
# --pin: pins the plant to CPU 0 and agent I to CPU I mod C (C = the online CPUs), through
# their --pin-cpu. On a 2-vCPU guest it took 4 robots' lockstep p50 to 0.84 x and their 1 kHz
# p50 to about 0.78 x, and changed little at 64 (docs/benchmarks.md, "Pinning"). Off by
# default: a pinned process waits for its CPU even when another one is idle, so on a machine
# shared with other work pinning can cost more than it saves.
#
# --rt-priority P: the plant and the agents run under SCHED_FIFO at priority P (1..99), through
# their --rt-priority; 0 (the default) keeps the normal scheduler. The recorder and the bridge
# always keep the normal one. Needs CAP_SYS_NICE or an RLIMIT_RTPRIO of at least P; a process
# refused the priority says so and runs normally. For real-time runs where a miss matters: on a
# 2-vCPU guest the normal scheduler left woken agents queued on a vCPU that other work held
# while the other vCPU idled; SCHED_FIFO moves them to the free one. It cut 4 robots' misses at
# 1 kHz from 166-314 to 9-46 a minute and the p99 of 64 robots at 100 Hz to 0.76 x, p50 within
# 3 % (docs/benchmarks.md, "The 100 Hz tail traced"). Not the default: a recorder started beside
# a SCHED_FIFO fleet on a loaded machine lost its first records in 2 of 3 CI runs.
#
# Once the fleet runs, launch.sh prints the commands that watch it and push a robot. On a
# terminal the recorder keeps one progress line at the bottom (step, time, worst formation and
# tracking error, deadline misses); with output to a file or pipe it stays off.
#
# Environment: FORMATION_BIN_DIR (use these binaries, do not build), FORMATION_PROFILE (the
# cargo profile it builds them with, default release; `fleet` is the whole-program-optimised
# one of Cargo.toml: about 0.8 x the loop latency and CPU of release at 64 robots, a longer
# first build), CARGO_TARGET_DIR (where cargo builds, honoured like any cargo setting),
# FORMATION_PREFIX (iceoryx2 resource prefix, default formation_), FORMATION_LOG (log filter,
# default info).
set -uo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
# The usage text is the comment block at the top of this file.
usage() { sed -n '2,/^[^#]/p' "${BASH_SOURCE[0]}" | sed '$d' | sed 's/^# \{0,1\}//'; }
die() { echo "launch.sh: $*" >&2; exit 2; }

scenario="" lockstep=0 out="" rate="" run="" allow=() record=1 no_record=0 plant_timeout="" verbose=()
only=() listen=() connect=() export_list="" import_list="" without=() pin=0 rt_priority=""
while (($#)); do
  case $1 in
    -h|--help) usage; exit 0 ;;
    --lockstep) lockstep=1 ;;
    --out) [[ $# -ge 2 ]] || die "--out needs a directory"; out=$2; shift ;;
    --rate-hz) [[ $# -ge 2 ]] || die "--rate-hz needs a rate"; rate=$2; shift ;;
    --run) [[ $# -ge 2 ]] || die "--run needs a name"; run=$2; shift ;;
    --prefix) [[ $# -ge 2 ]] || die "--prefix needs a value"; export FORMATION_PREFIX=$2; shift ;;
    --allow-violations) allow=(--allow-violations) ;;
    --verbose) verbose=(--verbose) ;;
    --pin) pin=1 ;;
    --rt-priority) [[ $# -ge 2 ]] || die "--rt-priority needs a priority P (1..99, 0: the normal scheduler)"; rt_priority=$2; shift ;;
    --no-record) no_record=1 ;;
    --plant-timeout) [[ $# -ge 2 ]] || die "--plant-timeout needs seconds"; plant_timeout=$2; shift ;;
    --only) [[ $# -ge 2 ]] || die "--only needs a list of parts (see --help)"; only+=("$2"); shift ;;
    --bridge-listen) [[ $# -ge 2 ]] || die "--bridge-listen needs an endpoint tcp/ADDR:PORT"; listen+=("$2"); shift ;;
    --bridge-connect) [[ $# -ge 2 ]] || die "--bridge-connect needs an endpoint tcp/HOST:PORT"; connect+=("$2"); shift ;;
    --bridge-export) [[ $# -ge 2 ]] || die "--bridge-export needs a list"; export_list=$2; shift ;;
    --bridge-import) [[ $# -ge 2 ]] || die "--bridge-import needs a list"; import_list=$2; shift ;;
    --start-without) [[ $# -ge 2 && $2 =~ ^[0-9]+$ ]] || die "--start-without needs a robot id I (1..n)"; without+=("$((10#$2))"); shift ;;
    -*) die "unknown option $1 (see --help)" ;;
    *) [[ -z $scenario ]] || die "more than one scenario given: $scenario, $1"; scenario=$1 ;;
  esac
  shift
done
scenario=${scenario:-$here/scenarios/paper-ellipse.toml}
[[ -f $scenario ]] || die "scenario file not found: $scenario"
if [[ -n $rate && $lockstep == 1 ]]; then die "--rate-hz and --lockstep exclude each other"; fi
if [[ -n $plant_timeout && ! $plant_timeout =~ ^[0-9]+([.][0-9]+)?$ ]]; then
  die "--plant-timeout needs seconds (a number), got '$plant_timeout'"
fi
if [[ -n $rate ]]; then
  # The plant's own rule (0 < R ≤ 100 kHz), checked here so that nothing is built or started.
  [[ $rate =~ ^[0-9]*[.]?[0-9]+([eE][-+]?[0-9]+)?$ ]] && awk -v r="$rate" 'BEGIN { exit !(r > 0 && r <= 100000) }' \
    || die "--rate-hz needs a positive rate in Hz of at most 100000, got '$rate'"
fi
# The scheduling of the plant and the agents: rt_priority stays empty for the normal scheduler.
if [[ -n $rt_priority ]]; then
  [[ $rt_priority =~ ^[0-9]+$ ]] && ((10#$rt_priority <= 99)) \
    || die "--rt-priority needs a SCHED_FIFO priority P of 1..99 (0: the normal scheduler), got '$rt_priority'"
  rt_priority=$((10#$rt_priority))
  ((rt_priority)) || rt_priority=""
fi
token='^[A-Za-z0-9_-]{1,64}$'
[[ -z $run || $run =~ $token ]] || die "--run '$run': a run name is 1..=64 characters of [A-Za-z0-9_-]"
[[ -z ${FORMATION_PREFIX:-} || $FORMATION_PREFIX =~ $token ]] \
  || die "--prefix / FORMATION_PREFIX '$FORMATION_PREFIX': 1..=64 characters of [A-Za-z0-9_-]"

# What this host starts: everything, or the parts named by --only.
start_plant=1 start_agents=all only_ids=()
if ((${#only[@]})); then
  [[ -n $run ]] || die "--only needs --run NAME: every host of the fleet must use the same run name"
  start_plant=0 start_agents=list record=0
  in_agents=0
  IFS=, read -r -a tokens <<<"$(IFS=,; echo "${only[*]}")"
  for tok in "${tokens[@]}"; do
    case $tok in
      plant) start_plant=1 in_agents=0 ;;
      monitor) record=1 in_agents=0 ;;
      agents=*) in_agents=1; tok=${tok#agents=}
        [[ -n $tok ]] || die "--only: agents= needs at least one id"
        only_ids+=("$tok") ;;
      "") die "--only: empty part in '${only[*]}'" ;;
      *) if ((in_agents)) && [[ $tok =~ ^[0-9]+$ ]]; then only_ids+=("$tok")
         else die "--only: unknown part '$tok' (parts: plant, monitor, agents=I,J,...)"; fi ;;
    esac
  done
  if ((record && no_record)); then die "--no-record excludes --only ...monitor"; fi
  if ((!start_plant && !record && ${#only_ids[@]} == 0)); then die "--only: nothing to start"; fi
fi
((no_record)) && record=0

# The bridge, if this host talks to others.
bridge=0
((${#listen[@]} + ${#connect[@]})) && bridge=1
for ep in "${listen[@]}" "${connect[@]}"; do
  [[ $ep =~ ^tcp/.+:[0-9]+$ ]] || die "bridge endpoint '$ep' is not tcp/ADDR:PORT"
done
for list in "$export_list" "$import_list"; do
  [[ -z $list ]] && continue
  ((bridge)) || die "--bridge-export/--bridge-import need --bridge-listen or --bridge-connect"
  IFS=, read -r -a tokens <<<"$list"
  ((${#tokens[@]})) || die "empty bridge channel list"
  for tok in "${tokens[@]}"; do
    case $tok in poses|commands|perturb|telemetry|all|none) ;;
      *) die "unknown bridge channel '$tok' (poses, commands, perturb, telemetry, all, none)" ;;
    esac
  done
done
export IOX2_LOG_LEVEL=${IOX2_LOG_LEVEL:-Error}

# formation-plant is always needed: it vets the scenario (and tells n) before anything starts.
needed=(formation-plant)
[[ $start_agents == all || ${#only_ids[@]} -gt 0 ]] && needed+=(formation-agent)
((record)) && needed+=(formation-monitor)
((bridge)) && needed+=(formation-bridge)
if [[ -n ${FORMATION_BIN_DIR:-} ]]; then
  bin=$FORMATION_BIN_DIR
else
  profile=${FORMATION_PROFILE:-release}
  [[ $profile =~ ^[A-Za-z0-9_-]+$ ]] || die "FORMATION_PROFILE '$profile': not a cargo profile name"
  # The monitor too: the commands printed below watch and push the fleet with it.
  build=(--bin formation-monitor)
  for b in "${needed[@]}"; do [[ $b == formation-monitor ]] || build+=(--bin "$b"); done
  # cargo's own progress is shown: the first build takes minutes.
  echo "launch.sh: building (cargo build --profile $profile ${build[*]})…" >&2
  (cd "$here" && cargo build --profile "$profile" "${build[@]}") \
    || { echo "launch.sh: build failed (FORMATION_PROFILE=$profile)" >&2; exit 1; }
  # Where cargo put them: CARGO_TARGET_DIR, build.target-dir of a config, or ./target; the dev
  # profile's folder is called debug.
  target=$(cd "$here" && cargo metadata --format-version 1 --no-deps 2>/dev/null \
    | sed -n 's/.*"target_directory":"\([^"]*\)".*/\1/p')
  [[ $profile == dev ]] && profile=debug
  bin=${target:-$here/target}/$profile
fi
for b in "${needed[@]}"; do
  [[ -x $bin/$b ]] || { echo "launch.sh: missing binary $bin/$b" >&2; exit 1; }
done

# Vet the scenario before anything starts: a refused scenario exits 2 here.
# Its report is shown only on refusal here: the plant prints it again when it starts.
report=$(mktemp)
desc=$("$bin/formation-plant" --scenario "$scenario" --describe "${allow[@]}" 2>"$report")
rc=$?
if ((rc != 0)); then cat "$report" >&2; rm -f "$report"; exit $rc; fi
rm -f "$report"
name=$(sed -n 's/^name=//p' <<<"$desc")
n=$(sed -n 's/^n=//p' <<<"$desc")

ids=()
if [[ $start_agents == all ]]; then
  for ((i = 1; i <= n; i++)); do ids+=("$i"); done
else
  declare -A seen=()
  for id in "${only_ids[@]}"; do
    [[ $id =~ ^[0-9]+$ ]] && ((10#$id >= 1 && 10#$id <= n)) \
      || die "--only: no agent $id in $scenario (agent ids are 1..$n)"
    id=$((10#$id))
    [[ -z ${seen[$id]:-} ]] || die "--only: agent $id given twice"
    seen[$id]=1 ids+=("$id")
  done
fi

if ((${#without[@]})); then
  ((lockstep)) && die "--start-without: lockstep waits for every controller; use real time"
  kept=()
  for id in "${without[@]}"; do
    ((id >= 1 && id <= n)) || die "--start-without: no robot $id in $scenario (robot ids are 1..$n)"
  done
  for i in "${ids[@]}"; do
    skip=0
    for id in "${without[@]}"; do ((i == id)) && skip=1; done
    ((skip)) || kept+=("$i")
  done
  ids=("${kept[@]}")
fi
without_arg=()
for id in "${without[@]}"; do without_arg+=(--start-without "$id"); done

# A unique run name by default, so that two fleets of one scenario never share a service.
run=${run:-$name-$(date +%Y%m%d-%H%M%S)-$$}
out=${out:-$here/runs/$run}
mkdir -p "$out" || die "cannot create output directory $out"

pids=() names=()
# On a terminal every prefixed line first clears the line, where the recorder's progress line
# may stand; that line is then drawn again below it.
clear_line=""
[[ -t 2 ]] && clear_line=$'\r\e[K'
spawn() { # spawn LABEL CMD...: runs CMD with its output prefixed by LABEL
  local label=$1; shift
  # The prefixers ignore SIGINT: a Ctrl-C in the terminal reaches the whole foreground group,
  # and a prefixer that died with it would take the fleet's last words (the plant's report,
  # the recorder's summary) with it, and fail the writes of the process it served.
  "$@" > >(trap '' INT; exec sed -u "s/^/[$label] /") \
    2> >(trap '' INT; exec sed -u "s/^/$clear_line[$label] /" >&2) &
  pids+=($!) names+=("$label")
}

# SIGTERM, not SIGINT: children started with & by a non-interactive shell ignore SIGINT.
stop_all() { # stop_all SIGNAL: signal every live child, give them 10 s, then SIGKILL
  # Each process follows the ordered stop (docs/faults.md): the plant ends the run and the
  # others leave when it says so, or 2 s after their signal; the recorder then writes its plots.
  local sig=$1 p
  for p in "${pids[@]}"; do kill "-$sig" "$p" 2>/dev/null; done
  for _ in $(seq 100); do
    local alive=0
    for p in "${pids[@]}"; do kill -0 "$p" 2>/dev/null && alive=1; done
    ((alive)) || return 0
    sleep 0.1
  done
  for p in "${pids[@]}"; do kill -KILL "$p" 2>/dev/null; done
}

on_signal() { # on_signal NAME: stop the fleet in order, exit 128 + the signal's number
  echo "launch.sh: interrupted (SIG$1); stopping the fleet" >&2
  stop_all TERM
  wait 2>/dev/null
  if ((record)) && ! rmdir "$out" 2>/dev/null; then
    echo "launch.sh: run recorded in $out (interrupted)" >&2
  fi
  exit $((128 + $(kill -l "$1")))
}
trap 'on_signal INT' INT
trap 'on_signal TERM' TERM

mode=(); [[ $lockstep == 1 ]] && mode=(--lockstep)
rate_arg=(); [[ -n $rate ]] && rate_arg=(--rate-hz "$rate")
timeout_arg=(); [[ -n $plant_timeout ]] && timeout_arg=(--plant-timeout "$plant_timeout")
parts=()
((bridge)) && parts+=(bridge)
((record)) && parts+=(recorder)
((${#ids[@]} == n)) && parts+=("all $n agents") || { ((${#ids[@]})) && parts+=("agents ${ids[*]}"); }
((start_plant)) && parts+=(plant)
sched=""; [[ -n $rt_priority ]] && sched="; the plant and the agents under SCHED_FIFO priority $rt_priority"
echo "launch.sh: fleet '$run': $n robots, $( ((lockstep)) && echo lockstep || echo "real time");" \
  "on this host: $(IFS=,; echo "${parts[*]}" | sed 's/,/, /g')$sched" >&2

# The bridge first, so that the local ports of the remote processes exist early.
bridge_cmd=() bridge_pid=""
if ((bridge)); then
  bridge_cmd=("$bin/formation-bridge" --scenario "$scenario" --run "$run")
  [[ -n ${FORMATION_PREFIX:-} ]] && bridge_cmd+=(--prefix "$FORMATION_PREFIX")
  for ep in "${listen[@]}"; do bridge_cmd+=(--listen "$ep"); done
  for ep in "${connect[@]}"; do bridge_cmd+=(--connect "$ep"); done
  [[ -n $export_list ]] && bridge_cmd+=(--export "$export_list")
  [[ -n $import_list ]] && bridge_cmd+=(--import "$import_list")
  bridge_cmd+=(--stats-json "$out/bridge.json")
  spawn bridge "${bridge_cmd[@]}"
  bridge_pid=${pids[-1]}
fi
if ((record)); then
  progress=(); [[ -t 2 ]] && progress=(--progress)
  spawn monitor "$bin/formation-monitor" record --scenario "$scenario" --run "$run" --out "$out" \
    "${mode[@]}" "${progress[@]}"
fi
# Robot I's agent command line into agent_cmd, for its start and its rejoin hint; with --pin
# on CPU I mod the online CPUs (the plant on CPU 0).
cpus=$(getconf _NPROCESSORS_ONLN 2>/dev/null || echo 1)
agent_cmd() {
  agent_cmd=("$bin/formation-agent" --scenario "$scenario" --id "$1" --run "$run" "${timeout_arg[@]}")
  if ((pin)); then agent_cmd+=(--pin-cpu "$(($1 % cpus))"); fi
  if [[ -n $rt_priority ]]; then agent_cmd+=(--rt-priority "$rt_priority"); fi
}
for i in "${ids[@]}"; do
  agent_cmd "$i"
  spawn "agent $i" "${agent_cmd[@]}"
done
if ((start_plant)); then
  wait_rec=(); ((record)) && wait_rec=(--wait-recorder)
  plant_pin=(); ((pin)) && plant_pin=(--pin-cpu 0)
  plant_rt=(); [[ -n $rt_priority ]] && plant_rt=(--rt-priority "$rt_priority")
  spawn plant "$bin/formation-plant" --scenario "$scenario" --run "$run" "${mode[@]}" "${rate_arg[@]}" \
    "${wait_rec[@]}" "${allow[@]}" "${verbose[@]}" "${without_arg[@]}" "${plant_pin[@]}" "${plant_rt[@]}"
fi
env_prefix="FORMATION_PREFIX=${FORMATION_PREFIX:-formation_}"
echo "launch.sh: watch it:     $env_prefix $bin/formation-monitor watch --scenario $scenario --run $run" >&2
echo "launch.sh: push robot 1: $env_prefix $bin/formation-monitor perturb --run $run --agent 1 --by 0,0.15" >&2

how() { # how STATUS: "status 1" or "status 137 (killed by SIGKILL)"
  local rc=$1
  if ((rc > 128)); then echo "status $rc (killed by SIG$(kill -l $((rc - 128)) 2>/dev/null || echo $((rc - 128))))"
  else echo "status $rc"; fi
}

# Wait for every child. The plant owns time: its failure, or any process refusing its input
# (status 2), stops the fleet. An agent, the recorder or the bridge dying mid-run does not: the
# plant holds and then stops the robots it no longer hears from, the others go on, and the
# process may be restarted by hand. The bridge serves the local processes: once they have all
# ended, it is stopped.
status=0 remaining=${#pids[@]} casualties=()
local_left=$remaining; ((bridge)) && local_left=$((local_left - 1))
bridge_stopping=0
while ((remaining > 0)); do
  if ((local_left == 0 && bridge && !bridge_stopping)) && [[ -n $bridge_pid ]]; then
    # This host's part is over. A moment for the bridge to carry the last samples (the last
    # poses to the remote agents, their last commands back), then stop it.
    bridge_stopping=1
    sleep 1
    kill -TERM "$bridge_pid" 2>/dev/null
    for _ in $(seq 100); do kill -0 "$bridge_pid" 2>/dev/null || break; sleep 0.1; done
    kill -KILL "$bridge_pid" 2>/dev/null
  fi
  finished=""
  wait -n -p finished "${pids[@]}" 2>/dev/null
  rc=$?
  [[ -n $finished ]] || break
  remaining=$((remaining - 1))
  for idx in "${!pids[@]}"; do
    [[ ${pids[$idx]} == "$finished" ]] || continue
    label=${names[$idx]}
    unset 'pids[idx]' 'names[idx]'
    if [[ $label == bridge ]]; then
      bridge_pid=""
      if ((bridge_stopping)); then
        if ((rc != 0)); then
          status=1
          echo "launch.sh: bridge (pid $finished) exited with $(how "$rc") when stopped" >&2
        fi
        continue
      fi
    else
      local_left=$((local_left - 1))
    fi
    ((rc == 0)) && [[ $label != bridge ]] && continue
    ((rc != 0)) && status=1
    if [[ $label == plant || $rc == 2 ]]; then
      echo "launch.sh: $label (pid $finished) exited with $(how "$rc"); stopping the fleet" >&2
      stop_all TERM
      wait 2>/dev/null
      remaining=0
    else
      ((rc != 0)) && casualties+=("$label ($(how "$rc"))")
      env_prefix="FORMATION_PREFIX=${FORMATION_PREFIX:-formation_}"
      if [[ $label == agent* ]]; then
        id=${label#agent }
        agent_cmd "$id"
        echo "launch.sh: $label (pid $finished) exited with $(how "$rc"); the fleet goes on" \
          "(the plant holds, then stops robot $id). To rejoin: $env_prefix ${agent_cmd[*]}" >&2
      elif [[ $label == bridge ]]; then
        echo "launch.sh: bridge (pid $finished) exited with $(how "$rc"); the fleet goes on" \
          "(the robots across the bridge are held, then stopped, until it is back). To restart" \
          "it: $env_prefix $(printf '%q ' "${bridge_cmd[@]}")" >&2
      else
        echo "launch.sh: $label (pid $finished) exited with $(how "$rc"); the fleet goes on" \
          "unrecorded. To attach a new monitor: $env_prefix" \
          "$bin/formation-monitor watch --scenario $scenario --run $run" >&2
      fi
    fi
  done
done
if ((${#casualties[@]})); then
  echo "launch.sh: the run went on without: ${casualties[*]}" >&2
fi
wait 2>/dev/null
if ((record)); then
  if rmdir "$out" 2>/dev/null; then
    # Nothing was written: the run never started.
    echo "launch.sh: nothing recorded (the run never started)" >&2
  else
    echo "launch.sh: run recorded in $out" >&2
  fi
fi
exit $status
