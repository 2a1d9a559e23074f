"""CommonRoad integration (``pip install -e '.[commonroad]'``): recorded scenarios, take-over
log replay with a supervised ego, bands fitted from recorded drivers (docs/commonroad.md).

A regular package; importing it loads nothing from ``commonroad-io`` (only
:func:`hmhs.integrations.commonroad.reader.load` does).
"""
