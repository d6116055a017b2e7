"""The paper's Table 1 experiment: ``runner`` drives it over the real services (``mimic experiment``),
``offline`` holds the same trial logic in-process (tests, tuning), ``figures`` draws it, ``healthcheck`` is the
liveliness probe of the docker-compose deployment."""
