#!/usr/bin/env python3
"""The fuzzing table of reports/reliability.md from fuzz/logs/NAME.log (run.sh's logs):
per target the executions, seconds, coverage, corpus size and crashes/hangs/OOMs seen."""
import os, re, sys

here = os.path.dirname(os.path.abspath(__file__))
rows = []
for t in sorted(f[:-3] for f in os.listdir(os.path.join(here, "fuzz_targets"))):
    log = os.path.join(here, "logs", t + ".log")
    if not os.path.exists(log):
        rows.append(f"| `{t}` | not run | | | | |")
        continue
    last = [l for l in open(log, errors="replace") if re.match(r"^#\d+: cov", l)]
    if not last:
        rows.append(f"| `{t}` | no statistics | | | | |")
        continue
    m = re.match(r"#(\d+): cov: (\d+) ft: \d+ corp: (\d+) exec/s: (\d+) oom/timeout/crash: (\d+)/(\d+)/(\d+) time: (\d+)s", last[-1])
    execs, cov, corp, eps, oom, to, crash, secs = m.groups()
    files = len(os.listdir(os.path.join(here, "corpus", t)))
    size = sum(os.path.getsize(os.path.join(here, "corpus", t, f)) for f in os.listdir(os.path.join(here, "corpus", t)))
    rows.append(f"| `{t}` | {int(execs):,} | {secs} | {eps} | {cov} | {files} ({size / 1024:.0f} KiB) | {oom} / {to} / {crash} |")
print("| target | executions | seconds | exec/s | coverage (edges) | corpus kept (files, size) | OOM / hang / crash |")
print("| --- | ---: | ---: | ---: | ---: | ---: | --- |")
print("\n".join(rows))
