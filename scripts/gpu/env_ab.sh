#!/usr/bin/env bash
# GPU run for issue 4, part 2: the environment benchmark at WORLDS x 2 robots with the contact capacities sized to
# the scene against the old fixed capacities (600 rows, 150 contacts), then with a looser solver tolerance (1e-5:
# on the CPU it cut the worst solve from 20 to 15 iterations), in one call so the rows share a machine.
# Then 12 solver iterations: what a lower cap would buy (it changes the grasp: SolverConfig.iterations); last, the
# dense constraint Jacobian (the same physics; Newton's "auto" picks sparse at 54 degrees of freedom). Each
# variant writes its own JSON (a cut-short call keeps the finished ones).
set -uo pipefail
python3 "$(dirname "$0")/check_deps.py" || exit 1  # a package left out of the staging stops the job here
nvidia-smi --query-gpu=name --format=csv,noheader | tee "$OUT/gpu.txt"
worlds=${ENV_WORLDS:-8192}
variants=("sized:{}" "old:{\"njmax\": 600, \"nconmax\": 150}" "tol1e-5:{\"tolerance\": 1e-5}" "it12:{\"iterations\": 12}" "dense:{\"jacobian\": \"dense\"}")
# VARIANTS="sized old" runs only those, in that order.
for v in "${variants[@]}"; do
  [ -n "${VARIANTS:-}" ] && [[ " $VARIANTS " != *" ${v%%:*} "* ]] && continue
  name=${v%%:*}; solver=${v#*:}
  args=(); [ "$solver" != "{}" ] && args=(--solver "$solver")
  timeout "${ENV_S:-150}" python -m decplm bench env --device "${DEVICE:-cuda}" --worlds "$worlds" --robots "${ROBOTS:-2}" \
    "${args[@]}" --json "$OUT/env_${worlds}_${name}.json" 2>&1 | grep -v '^Module ' | tail -4
done
ls -la "$OUT"
