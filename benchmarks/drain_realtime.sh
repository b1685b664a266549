#!/bin/bash
# The real-time drain flights of docs/energy.md ("Load"): modn fly per bundle x drain 1.0/1.3/1.6/2.0,
# alone or (MODE=load) with two `yes > /dev/null` beside it, bounded by timeout and ended by their pids.
# Run it inside `heavy --exclusive`; SPEED=1 or 10. One JSON line per flight to OUT.jsonl.
# usage (from the repo root): benchmarks/drain_realtime.sh MODE(idle|load) OUT.jsonl BUNDLE...   (inside heavy --exclusive)
mode=$1; out=$2; shift 2
pids=()
if [ "$mode" = load ]; then
  timeout 3000 yes > /dev/null & pids+=($!)
  timeout 3000 yes > /dev/null & pids+=($!)
  sleep 2
fi
for b in "$@"; do
  for d in 1.0 1.3 1.6 2.0; do
    up=$(uptime | sed 's/.*load average: //')
    f=${TMPDIR:-/tmp}/fly-s${SPEED:-10}-$(basename $b)-$mode-$d.json
    faults=""; [ "$d" != 1.0 ] && faults="--faults drain=$d"
    timeout 900 .venv/bin/modn fly --bundle "$b" $faults --seed 0 --max-steps 40 --speed ${SPEED:-10} --json > "$f" 2> "$f.err"
    rc=$?
    .venv/bin/python - "$f" "$mode" "$d" "$rc" "$up" "$b" >> "$out" <<'PY'
import json, sys
f, mode, d, rc, up, b = sys.argv[1:]
try:
    r = json.load(open(f))
except Exception as e:
    print(json.dumps({"bundle": b, "mode": mode, "drain": float(d), "rc": int(rc), "error": str(e), "load_before": up})); sys.exit()
holds = sum(o["holds"] for o in r["onboard"])
print(json.dumps({"bundle": b, "scenario": r["scenario"], "mode": mode, "drain": float(d), "rc": int(rc),
                  "violations": r["reserve_violations"], "below_zero": sum(e < 0 for e in r["energy_left"]),
                  "min_left": round(min(r["energy_left"]), 2), "home": r["drones_home"], "K": r["n_drones"],
                  "tasks": r["tasks_done"], "n_tasks": r["n_tasks"], "steps": r["steps"], "completed": r["completed"],
                  "holds": holds, "sim_tasks": r["simulation"].get("tasks_done"), "speed": r["speed"],
                  "wall_s": r["wall_s"], "load_before": up}))
PY
    tail -1 "$out"
  done
done
echo "load after: $(uptime)" >> "$out.log"
for p in "${pids[@]}"; do kill "$p" 2>/dev/null; done
wait
