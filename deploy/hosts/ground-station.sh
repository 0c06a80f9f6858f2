#!/bin/sh
# Ground-station host: records every message (OUT/run.mcap) and writes OUT/summary.json.
#   ROUTER=192.168.1.10:7447 [RUN=field] [SCENARIO=...] [OUT=runs/field] \
#       [LOG=full|standard|light] [LIVE=[HOST:]PORT] \
#       deploy/hosts/ground-station.sh [flags]
# The scenario is fetched from the world; SCENARIO (and scenario flags) only to check it.
# LIVE serves the run to Foxglove while it runs (loopback unless HOST says otherwise).
set -eu
here=$(cd "$(dirname "$0")" && pwd)
: "${ROUTER:?set ROUTER=HOST:PORT of the router host}"
run=${RUN:-field}
exec ${SOUNDSEEK:-soundseek} ground-station --config "$here/../zenoh/client.json5" \
    --mode client --connect "tcp/$ROUTER" --run "$run" \
    ${SCENARIO:+--scenario-file "$SCENARIO"} --out "${OUT:-runs/$run}" \
    --log "${LOG:-standard}" ${LIVE:+--live "$LIVE"} "$@"
