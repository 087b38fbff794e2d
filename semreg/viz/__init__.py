"""Views of a run: :mod:`semreg.viz.rerun_log` logs every step to rerun (``rerun`` extra);
:mod:`semreg.viz.report` draws the figures and tables of results (matplotlib)."""
