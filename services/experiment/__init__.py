"""The paper's Table 1 experiment: ``runner`` drives it over the real services (``mimic experiment``, ``mimic
evaluate``), ``offline`` holds the same trial logic in-process (tests, tuning), ``figures`` draws it."""
