# Shared by scripts/test-committed-snapshots and scripts/report-committed-snapshots: the commits
# that hold a cell's `run/latest` snapshot, and extracting one of them. Source it; not a command.

# Prints, oldest first, every commit that touched <latest>/weights.safetensors; fails when none did.
# Usage: snapshot_commits <cell's run/latest folder>
snapshot_commits() {
  local latest="$1" commits
  commits=$(git log --reverse --format=%H -- "$latest/weights.safetensors")
  [ -n "$commits" ] || { echo "$latest/weights.safetensors: no committed snapshot in git history" >&2; return 1; }
  echo "$commits"
}

# Writes the files of <latest> as <commit> holds them into <dest>; returns 1 when that commit
# stops tracking the snapshot (a restart, or the cell's end, touches it too).
# Usage: extract_snapshot <commit> <cell's run/latest folder> <dest folder>
extract_snapshot() {
  local commit="$1" latest="$2" dest="$3" file
  git cat-file -e "$commit:$latest/weights.safetensors" 2>/dev/null || return 1
  mkdir -p "$dest"
  for file in $(git ls-tree --name-only "$commit" "$latest/"); do
    git show "$commit:$file" > "$dest/$(basename "$file")"
  done
}
