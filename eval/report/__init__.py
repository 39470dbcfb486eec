"""The eval's outputs: results.json read back (:mod:`.results`), the Markdown report and its figures."""
