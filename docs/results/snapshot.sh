#!/usr/bin/env bash
# Commit a consistent copy of run stores that a live job is still writing.
#
#   docs/results/snapshot.sh "message" docs/results/<name>/run/run.sqlite [more stores...] [-- other paths]
#
# Each store is copied with SQLite's online backup (a consistent snapshot, whatever the writer
# is doing), the copy's blob is staged under the store's own path (the live file is never
# touched), and the staged snapshots plus the plain paths after `--` are committed. A session
# that is cut off then loses at most the work since its last snapshot, not since its last stop.
set -euo pipefail
msg=$1; shift
tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT
while [[ $# -gt 0 && $1 != "--" ]]; do
    store=$1; shift
    sqlite3 "$store" ".backup '$tmp/copy.sqlite'"
    [[ $(sqlite3 "$tmp/copy.sqlite" "PRAGMA integrity_check") == ok ]] || { echo "snapshot of $store is not ok" >&2; exit 1; }
    blob=$(git hash-object -w "$tmp/copy.sqlite")
    git update-index --add --cacheinfo "100644,$blob,$store"
done
[[ $# -gt 0 ]] && { shift; [[ $# -gt 0 ]] && git add -- "$@"; }
git commit -q -m "$msg" && git log --oneline -1
