"""graspstate in Foxglove: the converter (``core``), the live service (``service``), the export
and snapshot helpers (``offline``, ``snapshot``) and the layout (``layout``); see
``docs/foxglove/README.md``."""
