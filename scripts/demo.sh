#!/bin/sh
# A simulated participant session of protocols/quick.yaml (3 trials of 5 s, a generated
# pilot order: the quick protocol has no schedule; scripted questionnaire answers) in ./.venv, creating it and installing ".[all]" first if needed.
# Each call writes a new file data/DEMO.h5, data/DEMO-2.h5, ... (never overwrites one).
# Further arguments go to `softnash run` (e.g. --realtime, --display).
. "$(dirname "$0")/venv.sh"

id=DEMO
n=1
while [ -e "data/$id.h5" ]; do
    n=$((n + 1))
    id=DEMO-$n
done
softnash run protocols/quick.yaml --participant "$id" --device sim --pilot --data data \
    --answers protocols/answers-example.yaml "$@" || exit

cat <<MSG

The session is in data/$id.h5 (folder $(pwd)/data).
To look at it, put softnash on your PATH (this shell only), then export its trials:
    . .venv/bin/activate
    softnash export data/$id.h5 --out out/$id.csv   # one CSV row per trial: mode, RMS error, conflict, SoAS, TLX
MSG
