"""The semantic map: built from a mapping run with known poses (``builder``), stored and
queried (``semantic_map``)."""
