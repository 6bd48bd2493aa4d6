"""The fault-suite report: newest record per scenario, every scenario listed, the doc's block replaced."""

from __future__ import annotations

import json

from server.tools import reliability_report as rr


def test_the_table_lists_all_scenarios_keeps_the_newest_record_and_replaces_only_its_block(tmp_path):
    results = tmp_path / "r.jsonl"
    rows = [
        {
            "scenario": 2,
            "name": "unplug",
            "expected": "safe",
            "measured": "old",
            "passed": False,
            "figures": {},
            "at": "t1",
        },
        {
            "scenario": 2,
            "name": "unplug",
            "expected": "safe",
            "measured": "120 ms",
            "passed": True,
            "figures": {},
            "at": "t2",
        },
        {
            "scenario": 9,
            "name": "bad | bytes",
            "expected": "rejected",
            "measured": "ok",
            "passed": True,
            "figures": {},
            "at": "t3",
        },
    ]
    results.write_text("\n".join(json.dumps(r) for r in rows) + "\nnot json\n")
    doc = tmp_path / "reliability.md"
    doc.write_text(f"# R\n\nintro\n\n{rr.START}\nold table\n{rr.END}\n\n## Soak\nkept\n")
    rr.main(["--results", str(results), "--doc", str(doc)])
    text = doc.read_text()
    assert "old table" not in text and "intro" in text and "## Soak\nkept" in text
    assert "| 2 | unplug | safe | 120 ms | yes |" in text and "| old |" not in text
    assert "bad \\| bytes" in text  # pipes escaped
    assert text.count("not run in the recorded suite") == 12  # 14 scenarios, 2 recorded
    assert "Recorded t1 to t3" not in text and "Recorded t2 to t3." in text
