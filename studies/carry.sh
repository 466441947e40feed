#!/usr/bin/env bash
# Carry a study's working database and its runs' checkpoints between machines (a session's machine is
# not always kept): `carry.sh STUDY_FOLDER WORK_DIR save|restore`.  `save` (after stopping the study's
# run.sh with `kill -TERM -- -PGID`, so every run in flight is KILLED with a checkpoint) writes
# carry/working.db.gz and a copy of the artifact tree, carry/artifacts/, into the study's folder;
# `restore` puts them back at the paths the database records, and run.sh resumes.  The tree is copied file
# by file, not as one archive, so a commit of the carry adds only what changed since the last one (the
# latest checkpoint, new replay chunks, new final policies): git keeps each unchanged file once, where a
# fresh tar of the whole tree was a new 31 MB object at every save.
set -euo pipefail
here=${1:?usage: carry.sh STUDY_FOLDER WORK_DIR save|restore}
work=${2:?usage: carry.sh STUDY_FOLDER WORK_DIR save|restore}
db=$work/working.db
case "${3:-}" in
  save)
    mkdir -p "$here/carry"
    python3 -c "import sqlite3,sys; s=sqlite3.connect(sys.argv[1]); d=sqlite3.connect(sys.argv[2]); s.backup(d); d.close()" \
      "$db" "$here/carry/working.db"
    gzip -f "$here/carry/working.db"
    # every artifact directory of a run that is not COMPLETED (its checkpoint and replay chunks), and the
    # final policy of every run (for the stress and latent-use evaluations still to come)
    rm -rf "$here/carry/artifacts" "$here/carry/artifacts.tar"
    cp -a "$work/working.artifacts" "$here/carry/artifacts"
    ls -la "$here/carry"
    ;;
  restore)
    mkdir -p "$work"
    gunzip -c "$here/carry/working.db.gz" > "$db"
    if [ -d "$here/carry/artifacts" ]; then
      rm -rf "$work/working.artifacts" && cp -a "$here/carry/artifacts" "$work/working.artifacts"
    else  # a carry saved before the tree was copied file by file
      tar -xf "$here/carry/artifacts.tar" -C "$work"
    fi
    ls -la "$work"
    ;;
  *) echo "usage: carry.sh STUDY_FOLDER WORK_DIR save|restore" >&2; exit 2 ;;
esac
