"""Action-classifier agreement per maneuver, by the frame where the expert's aerobatic core
starts in its window: `python3 by_core.py PAIRS.jsonl` on a file of `aerodm eval-model --pairs`."""
import json
import sys

BANDS = [(0, 15), (15, 25), (25, 35), (35, 61)]
for fn in sys.argv[1:]:
    pairs = [json.loads(line) for line in open(fn)]
    for man in sorted({p['maneuver'] for p in pairs}):
        rows = [p for p in pairs if p['maneuver'] == man]
        cells = []
        for lo, hi in BANDS:
            band = [p for p in rows if p['expert']['core'] and lo <= p['expert']['core'][0] < hi]
            named = sum(p['named'] == man for p in band)
            cells.append(f"frames {lo}-{hi - 1}: {len(band)}, " + (f"{100 * named / len(band):.0f} %" if band else "-"))
        print(fn, man, ' | '.join(cells))
