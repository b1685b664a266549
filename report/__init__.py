"""`modn report DIR`: one self-contained HTML page of what a folder holds (docs/report.md).

The package reads files only (a training run, a bundle, a flight report and its decision logs,
a benchmark, a study's results: whatever DIR holds) and imports nothing of ours but
``mission``, so it can describe the output of any step without running it again.
"""
from .page import build_page, write_report
from .sources import Holdings, find_holdings

__all__ = ["Holdings", "build_page", "find_holdings", "write_report"]
