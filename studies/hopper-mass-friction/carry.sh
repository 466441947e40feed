#!/usr/bin/env bash
# carry.sh save|restore: this study's working database and checkpoints (studies/carry.sh; default
# directory /work/hmf, or $STUDY_DIR).
here=$(cd "$(dirname "$0")" && pwd)
exec bash "$here/../carry.sh" "$here" "${STUDY_DIR:-/work/hmf}" "$@"
