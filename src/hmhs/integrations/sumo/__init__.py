"""SUMO integration (``pip install -e '.[sumo]'``): networks, calibration, episodes, supervision.

A regular package (not a namespace directory) so that wheels and non-editable installs ship it
(``setuptools.find_packages`` skips directories without ``__init__.py``) and the API reference
finds it. Importing it loads nothing from SUMO; see ``docs/sumo.md``.
"""
