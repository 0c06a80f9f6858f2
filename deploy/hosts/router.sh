#!/bin/sh
# Router host: a Zenoh router with deploy/zenoh/router.json5 (listens on tcp/0.0.0.0:7447).
#   deploy/hosts/router.sh                       # extra flags go to `soundseek router`
# Start it first: the other hosts' clients fail at open while no router is up.
set -eu
here=$(cd "$(dirname "$0")" && pwd)
exec ${SOUNDSEEK:-soundseek} router --config "$here/../zenoh/router.json5" "$@"
