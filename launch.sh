#!/usr/bin/env bash
# Spawns a whole fleet from one scenario file: the recorder, one agent per robot, the plant.
#
#   ./launch.sh [SCENARIO] [--lockstep] [--out DIR] [--rate-hz R] [--run NAME]
#               [--prefix PREFIX] [--allow-violations] [--no-record]
#
# Time starts once every agent and the recorder are connected. The fleet stops cleanly at the
# end of the scenario, on Ctrl-C (SIGINT) or SIGTERM, when the plant fails, or when a process
# refuses its input (exit 2). An agent or the recorder dying mid-run is reported with the
# command that restarts it, and the fleet goes on without it. Any failure is named and makes
# the exit status non-zero. No process is left behind.
#
# Environment: FORMATION_BIN_DIR (use these binaries, do not build), FORMATION_PREFIX
# (iceoryx2 resource prefix, default formation_), FORMATION_LOG (log filter, default info).
set -uo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
usage() { sed -n '2,14p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; }
die() { echo "launch.sh: $*" >&2; exit 2; }

scenario="" lockstep=0 out="" rate="" run="" allow=() record=1
while (($#)); do
  case $1 in
    -h|--help) usage; exit 0 ;;
    --lockstep) lockstep=1 ;;
    --out) [[ $# -ge 2 ]] || die "--out needs a directory"; out=$2; shift ;;
    --rate-hz) [[ $# -ge 2 ]] || die "--rate-hz needs a rate"; rate=$2; shift ;;
    --run) [[ $# -ge 2 ]] || die "--run needs a name"; run=$2; shift ;;
    --prefix) [[ $# -ge 2 ]] || die "--prefix needs a value"; export FORMATION_PREFIX=$2; shift ;;
    --allow-violations) allow=(--allow-violations) ;;
    --no-record) record=0 ;;
    -*) die "unknown option $1 (see --help)" ;;
    *) [[ -z $scenario ]] || die "more than one scenario given: $scenario, $1"; scenario=$1 ;;
  esac
  shift
done
scenario=${scenario:-$here/scenarios/paper-ellipse.toml}
[[ -f $scenario ]] || die "scenario file not found: $scenario"
if [[ -n $rate && $lockstep == 1 ]]; then die "--rate-hz and --lockstep exclude each other"; fi
export IOX2_LOG_LEVEL=${IOX2_LOG_LEVEL:-Error}

if [[ -n ${FORMATION_BIN_DIR:-} ]]; then
  bin=$FORMATION_BIN_DIR
else
  echo "launch.sh: building (cargo build --release)…" >&2
  (cd "$here" && cargo build --release --quiet --bins) || { echo "launch.sh: build failed" >&2; exit 1; }
  bin=$here/target/release
fi
needed=(formation-plant formation-agent); ((record)) && needed+=(formation-monitor)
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
# A unique run name by default, so that two fleets of one scenario never share a service.
run=${run:-$name-$(date +%Y%m%d-%H%M%S)-$$}
out=${out:-$here/runs/$run}
mkdir -p "$out" || die "cannot create output directory $out"

pids=() names=()
spawn() { # spawn LABEL CMD...: runs CMD with its output prefixed by LABEL
  local label=$1; shift
  "$@" > >(sed -u "s/^/[$label] /") 2> >(sed -u "s/^/[$label] /" >&2) &
  pids+=($!) names+=("$label")
}

# SIGTERM, not SIGINT: children started with & by a non-interactive shell ignore SIGINT.
stop_all() { # stop_all SIGNAL: signal every live child, give them 5 s, then SIGKILL
  local sig=$1 p
  for p in "${pids[@]}"; do kill "-$sig" "$p" 2>/dev/null; done
  for _ in $(seq 50); do
    local alive=0
    for p in "${pids[@]}"; do kill -0 "$p" 2>/dev/null && alive=1; done
    ((alive)) || return 0
    sleep 0.1
  done
  for p in "${pids[@]}"; do kill -KILL "$p" 2>/dev/null; done
}

on_signal() {
  echo "launch.sh: interrupted; stopping the fleet" >&2
  stop_all TERM
  wait 2>/dev/null
  echo "launch.sh: run recorded in $out (interrupted)" >&2
  exit 130
}
trap on_signal INT TERM

mode=(); [[ $lockstep == 1 ]] && mode=(--lockstep)
rate_arg=(); [[ -n $rate ]] && rate_arg=(--rate-hz "$rate")
echo "launch.sh: fleet '$run': $n robots, $( ((lockstep)) && echo lockstep || echo "real time")" >&2

if ((record)); then
  spawn monitor "$bin/formation-monitor" record --scenario "$scenario" --run "$run" --out "$out" "${mode[@]}"
fi
for ((i = 1; i <= n; i++)); do
  spawn "agent $i" "$bin/formation-agent" --scenario "$scenario" --id "$i" --run "$run"
done
wait_rec=(); ((record)) && wait_rec=(--wait-recorder)
spawn plant "$bin/formation-plant" --scenario "$scenario" --run "$run" "${mode[@]}" "${rate_arg[@]}" \
  "${wait_rec[@]}" "${allow[@]}"

how() { # how STATUS: "status 1" or "status 137 (killed by SIGKILL)"
  local rc=$1
  if ((rc > 128)); then echo "status $rc (killed by SIG$(kill -l $((rc - 128)) 2>/dev/null || echo $((rc - 128))))"
  else echo "status $rc"; fi
}

# Wait for every child. The plant owns time: its failure, or any process refusing its input
# (status 2), stops the fleet. An agent or the recorder dying mid-run does not: the plant holds
# and then stops that robot, the others go on, and the process may be restarted by hand.
status=0 remaining=${#pids[@]} casualties=()
while ((remaining > 0)); do
  finished=""
  wait -n -p finished "${pids[@]}" 2>/dev/null
  rc=$?
  [[ -n $finished ]] || break
  remaining=$((remaining - 1))
  for idx in "${!pids[@]}"; do
    [[ ${pids[$idx]} == "$finished" ]] || continue
    label=${names[$idx]}
    unset 'pids[idx]' 'names[idx]'
    ((rc == 0)) && continue
    status=1
    if [[ $label == plant || $rc == 2 ]]; then
      echo "launch.sh: $label (pid $finished) exited with $(how "$rc"); stopping the fleet" >&2
      stop_all TERM
      wait 2>/dev/null
      remaining=0
    else
      casualties+=("$label ($(how "$rc"))")
      if [[ $label == agent* ]]; then
        id=${label#agent }
        echo "launch.sh: $label (pid $finished) exited with $(how "$rc"); the fleet goes on" \
          "(the plant holds, then stops robot $id). To rejoin: FORMATION_PREFIX=${FORMATION_PREFIX:-formation_}" \
          "$bin/formation-agent --scenario $scenario --id $id --run $run" >&2
      else
        echo "launch.sh: $label (pid $finished) exited with $(how "$rc"); the fleet goes on" \
          "unrecorded. To attach a new monitor: FORMATION_PREFIX=${FORMATION_PREFIX:-formation_}" \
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
  echo "launch.sh: run recorded in $out" >&2
fi
exit $status
