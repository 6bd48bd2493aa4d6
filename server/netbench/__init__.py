"""Network impairment and measurement in network namespaces: ``igbt netbench`` (issue 16, docs/multi-host.md)."""
