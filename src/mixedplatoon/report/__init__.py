"""The report: one page over every experiment (``report.page``) and the reproduce run
(``report.reproduce``). Figures are drawn by ``mixedplatoon.plotting``."""
