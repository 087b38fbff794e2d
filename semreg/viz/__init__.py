"""Live views of a run: :mod:`semreg.viz.rerun_log` logs every step to rerun (``rerun`` extra)."""
