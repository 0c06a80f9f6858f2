#!/bin/sh
# World host: bodies, sources, acoustics and the lockstep clock of the run.
#   ROUTER=192.168.1.10:7447 [RUN=field] [SCENARIO=deploy/scenarios/multi.toml] \
#       deploy/hosts/world.sh [--join-timeout 120] [scenario overrides]
set -eu
here=$(cd "$(dirname "$0")" && pwd)
: "${ROUTER:?set ROUTER=HOST:PORT of the router host}"
exec ${SOUNDSEEK:-soundseek} world --config "$here/../zenoh/client.json5" \
    --mode client --connect "tcp/$ROUTER" --run "${RUN:-field}" \
    --scenario-file "${SCENARIO:-$here/../scenarios/multi.toml}" "$@"
