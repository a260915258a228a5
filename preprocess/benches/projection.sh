#!/bin/bash
# The projection of BENCHMARKS.md ("Projected time of the method's
# dataset"): `preprocess shard --folds 8 --pairs 10` timed by
# /usr/bin/time on two sizes of recordings, several `preprocess` binaries
# alternating within each round (size 1 with every binary, then size 2).
#
#   bash preprocess/benches/projection.sh ROUNDS SMALL_RECORDINGS LARGE_RECORDINGS BIN...
#
# Prints one line per run: round, size, binary, wall s, user s, sys s,
# peak RSS KB. Each output is removed before its binary's next run; the
# last outputs stay in /tmp/projection-<n> (n = the binary's position), to
# compare with `diff -r`.
set -euo pipefail
rounds=$1 small=$2 large=$3
shift 3
for r in $(seq 1 "$rounds"); do
  for size in "$small" "$large"; do
    n=0
    for bin in "$@"; do
      n=$((n + 1))
      out=/tmp/projection-$n
      rm -rf "$out"
      /usr/bin/time -f "$r $size $bin %e %U %S %M" -o /tmp/projection-$n.time \
        "$bin" shard --input "$size" --output "$out" --folds 8 --pairs 10 --quiet > /tmp/projection-$n.log 2>&1
      cat /tmp/projection-$n.time
    done
  done
done
