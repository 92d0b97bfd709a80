"""The inverse-rendering suite: fits by gradient descent, raymarch against prbvolpath. Entry: density_fit.py."""
