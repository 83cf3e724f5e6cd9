"""The ftsm-crane command line and what it needs: bags read back, plots, reports, tuning, identification."""
