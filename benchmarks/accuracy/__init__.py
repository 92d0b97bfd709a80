"""The accuracy suite (issue 6): speed against error of raymarch and volpath, scaling. Entry: run.py."""
