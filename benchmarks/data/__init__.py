"""The data suite: how fast mitvol reads the files users bring. Entry: dicom_load.py."""
