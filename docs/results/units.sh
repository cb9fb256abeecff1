# Units of work for the sweep scripts beside it (sourced, not run): a sweep is a list of
# independent jobs; job j belongs to unit j mod N. Any machine can run one unit alone into a
# directory the machines share, and `--merge DIR` prints what the one-machine run prints, the
# same bytes, or refuses, naming the missing or foreign unit and the missing job. The
# one-machine run is unit 0 of 1 into a directory of its own, then the merge: one code path.
#
#   SCRIPT --unit I --units N --dir DIR ARGS...   # one unit (on a cluster: the array's index)
#   SCRIPT --merge DIR                            # after every unit: the sweep's output
#   SCRIPT ARGS...                                # the whole sweep on this machine
#
# A unit's stamp, DIR/unit-I-of-N.stamp, is written last (atomically), once all its jobs
# succeeded; it holds the sweep's protocol (its arguments, the settings it reads from the
# environment, the program's version), which every unit of one sweep must share.

units_index=0
units_count=1
units_dir=""
units_merge=""
units_args=()

# Reads --unit, --units, --dir and --merge from the script's arguments; the rest go to
# units_args.
units_parse() {
  while [ $# -gt 0 ]; do
    case "$1" in
      --unit) units_index="$2"; shift 2 ;;
      --units) units_count="$2"; shift 2 ;;
      --dir) units_dir="$2"; shift 2 ;;
      --merge) units_merge="$2"; shift 2 ;;
      *) units_args+=("$1"); shift ;;
    esac
  done
  case "$units_index$units_count" in
    *[!0-9]*) echo "units: --unit and --units take whole numbers" >&2; exit 2 ;;
  esac
  if [ "$units_count" -lt 1 ] || [ "$units_index" -ge "$units_count" ]; then
    echo "units: unit $units_index of $units_count does not exist (0 ≤ I < N)" >&2
    exit 2
  fi
  if [ "$units_count" -gt 1 ] && [ -z "$units_dir" ]; then
    echo "units: a unit of several needs --dir, the directory the units share" >&2
    exit 2
  fi
}

# After the script defines `summary DIR`: with --merge DIR, prints the summary and exits; with
# no other arguments, prints the usage ("$0 $1") and exits 2. Otherwise sets `work` (a
# temporary directory, removed on exit) and `dir`, where the unit's results go (--dir, or a
# directory inside `work` when the whole sweep runs here).
units_begin() {
  if [ -n "$units_merge" ]; then
    summary "$units_merge"
    exit 0
  fi
  if [ ${#units_args[@]} -eq 0 ]; then
    echo "usage: $0 $1" >&2
    exit 2
  fi
  work=$(mktemp -d)
  trap 'rm -rf "$work"' EXIT
  dir=${units_dir:-$work/results}
  mkdir -p "$dir"
}

# Once the unit's jobs are done: writes its stamp (the protocol, on stdin) into `dir` and,
# when the whole sweep ran here, prints the summary.
units_end() {
  units_stamp "$dir"
  if [ -z "$units_dir" ]; then
    summary "$dir"
  fi
}

# Whether job $1 is this unit's.
units_mine() {
  [ $(( $1 % units_count )) -eq "$units_index" ]
}

# Writes this unit's stamp into DIR ($1), holding the protocol given on stdin, once its jobs
# are done.
units_stamp() {
  local stamp="$1/unit-$units_index-of-$units_count.stamp"
  cat > "$stamp.partial"
  mv "$stamp.partial" "$stamp"
}

# At the merge: checks that every unit of DIR finished the same protocol, and prints it.
units_protocol() {
  local dir="$1" first="" n="" i
  first=$(ls "$dir"/unit-*-of-*.stamp 2>/dev/null | head -1)
  if [ -z "$first" ]; then
    echo "merge: $dir holds no finished unit (no unit-I-of-N.stamp)" >&2
    return 1
  fi
  n=${first##*-of-}
  n=${n%.stamp}
  local missing=()
  for i in $(seq 0 $((n - 1))); do
    local stamp="$dir/unit-$i-of-$n.stamp"
    if [ ! -f "$stamp" ]; then
      missing+=("$i")
    elif ! cmp -s "$stamp" "$first"; then
      echo "merge: unit $i of $n ($stamp) ran another protocol than $(basename "$first"):" >&2
      diff "$first" "$stamp" | sed 's/^/  /' >&2 || true
      return 1
    fi
  done
  if [ ${#missing[@]} -gt 0 ]; then
    echo "merge: unit(s) ${missing[*]} of $n did not finish (no stamp in $dir); nothing written" >&2
    return 1
  fi
  for other in "$dir"/unit-*-of-*.stamp; do
    case "$other" in
      *-of-"$n".stamp) ;;
      *) echo "merge: $other belongs to a split into another number of units than $n" >&2; return 1 ;;
    esac
  done
  cat "$first"
}

# At the merge: fails naming the job whose result file $2 (in DIR $1) is missing.
units_result() {
  if [ ! -f "$1/$2" ]; then
    echo "merge: no result $2 in $1 although its unit finished; nothing written" >&2
    return 1
  fi
  cat "$1/$2"
}
