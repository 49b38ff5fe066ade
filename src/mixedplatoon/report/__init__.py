"""Reports: figures (``report.figures``, matplotlib, imported lazily), the experiment pages, and
atomic file output (re-exported from ``mixedplatoon.runner``)."""

from mixedplatoon.runner import atomic_path, atomic_write_text

__all__ = ["atomic_path", "atomic_write_text"]
