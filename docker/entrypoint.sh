#!/bin/sh
# Apply the database migrations, then run the given command (default: phri serve).
# The database may still be starting (compose waits for its health check, other hosts may not):
# retry the upgrade for up to a minute before giving up.
set -eu
tries=0
until phri db upgrade; do
    tries=$((tries + 1))
    if [ "$tries" -ge 30 ]; then
        echo "phri-entrypoint: the database did not accept the migrations; giving up" >&2
        exit 1
    fi
    echo "phri-entrypoint: database not ready, retrying in 2 s ($tries/30)" >&2
    sleep 2
done
exec "$@"
