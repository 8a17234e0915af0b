#!/usr/bin/env bash
# Bring a SMoFinder index in line with its library folder: the job cron runs.
#
#   pipeline/reindex.sh DATA_DIR SHARDS_DIR [more 'smofinder reindex' options]
#
# stdout: one line per run, the time (UTC) and the summary; stderr: the files
# that could not be indexed and any damaged shard. Exit status 0: done;
# 1: some file could not be indexed (the others are); 75: another writer still
# holds the index, this run did nothing (the next one catches up); 2: usage.
# SMOFINDER names the smofinder command (default: this checkout's .venv).
set -euo pipefail
here="$(cd "$(dirname "$0")/.." && pwd)"
smofinder="${SMOFINDER:-$here/.venv/bin/smofinder}"
if [ $# -lt 2 ]; then
  echo "usage: $0 DATA_DIR SHARDS_DIR [smofinder reindex options]" >&2
  exit 2
fi
data="$1" shards="$2"
shift 2
summary="$(nice -n 10 "$smofinder" reindex "$data" --shards "$shards" --no-wait --quiet "$@")" && status=0 || status=$?
[ -n "$summary" ] && echo "$(date -u +%Y-%m-%dT%H:%M:%SZ) $summary"
exit "$status"
