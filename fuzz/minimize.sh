#!/usr/bin/env bash
# Minimizes each target's corpus to the inputs that keep its coverage (libFuzzer's -merge=1),
# keeping the seeds under their seed- names: what is committed and replayed by CI.
#   fuzz/minimize.sh [NAME ...]
set -euo pipefail
cd "$(dirname "$0")"
bin=target/x86_64-unknown-linux-gnu/release
names=("$@")
if [ ${#names[@]} -eq 0 ]; then names=($(ls fuzz_targets | sed 's/\.rs$//')); fi
for n in "${names[@]}"; do
  rm -rf "corpus.min/$n"; mkdir -p "corpus.min/$n"
  "$bin/$n" -merge=1 -timeout=5 -rss_limit_mb=2048 "corpus.min/$n" "corpus/$n" > "logs/$n.merge.log" 2>&1
  # The seeds keep their names (the corpus test checks they are accepted).
  for s in corpus/$n/seed-*; do
    h=$(sha1sum "$s" | cut -d' ' -f1); rm -f "corpus.min/$n/$h"; cp "$s" "corpus.min/$n/"
  done
  before=$(ls "corpus/$n" | wc -l)
  rm -rf "corpus/$n"; mv "corpus.min/$n" "corpus/$n"
  echo "$n: $before → $(ls "corpus/$n" | wc -l) inputs, $(du -sk "corpus/$n" | cut -f1) KiB"
done
rmdir corpus.min 2>/dev/null || true
