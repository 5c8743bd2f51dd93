"""OpenStreetMap: reading real map files into a drivable road graph (``ingest``) and planning routes on it
(``planner``)."""
