#!/bin/sh
# Agent host: one robot, agent ID (0-based; ids 0..N-1 must all be started once).
#   ROUTER=192.168.1.10:7447 [RUN=field] [SCENARIO=...] deploy/hosts/agent.sh ID [flags]
# The scenario is fetched from the world; SCENARIO (and scenario flags) only to check it.
set -eu
here=$(cd "$(dirname "$0")" && pwd)
: "${ROUTER:?set ROUTER=HOST:PORT of the router host}"
id=${1:?usage: deploy/hosts/agent.sh ID [flags]}
shift
exec ${SOUNDSEEK:-soundseek} agent --id "$id" --config "$here/../zenoh/client.json5" \
    --mode client --connect "tcp/$ROUTER" --run "${RUN:-field}" \
    ${SCENARIO:+--scenario-file "$SCENARIO"} "$@"
