#!/usr/bin/env python3
"""The library's module graph from its `crate::` paths: which top-level module uses which.

Prints each module's dependencies and every pair that uses each other (a back-edge), and exits
non-zero if there is one. Run from the repository root: `python3 scripts/module_graph.py`.
"""
import pathlib
import re
import sys

src = pathlib.Path("src")
mods = sorted(
    p.stem if p.is_file() else p.name
    for p in src.iterdir()
    if (p.is_dir() and p.name != "bin") or (p.suffix == ".rs" and p.stem not in ("lib", "main"))
)
uses = {m: set() for m in mods}
for m in mods:
    files = [src / f"{m}.rs"] if (src / f"{m}.rs").exists() else sorted((src / m).rglob("*.rs"))
    for f in files:
        text = f.read_text()
        # doc comments and string literals may name modules without using them
        code = "\n".join(l for l in text.splitlines() if not l.lstrip().startswith("//"))
        for d in re.findall(r"\bcrate::(\w+)", code):
            if d in uses and d != m:
                uses[m].add(d)
        # `use crate::{a, b::c}` groups
        for group in re.findall(r"\bcrate::\{([^}]*)\}", code):
            for d in re.findall(r"(?:^|,)\s*(\w+)", group):
                if d in uses and d != m:
                    uses[m].add(d)
for m in mods:
    print(f"{m:>10} → {', '.join(sorted(uses[m])) or '—'}")
# Layers: a module sits one above the highest module it uses; a cycle leaves modules unplaced.
layer = {}
while len(layer) < len(mods):
    ready = [m for m in mods if m not in layer and all(d in layer for d in uses[m])]
    if not ready:
        stuck = [m for m in mods if m not in layer]
        print("cycle among: " + ", ".join(f"{m} → {', '.join(sorted(uses[m] & set(stuck)))}" for m in stuck))
        sys.exit(1)
    for m in ready:
        layer[m] = 1 + max((layer[d] for d in uses[m]), default=-1)
print()
for k in range(max(layer.values()), -1, -1):
    print(f"layer {k}: {', '.join(m for m in mods if layer[m] == k)}")
