"""The plant: the simulated hexapod on its course (``sim``), headless and free of any transport."""
