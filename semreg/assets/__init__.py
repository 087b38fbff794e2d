"""Data files shipped with semreg (the trained embedded classifier, cached prompt features)."""
