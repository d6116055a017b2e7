"""Imitation policies (particle filter, KNN, GMM) and the process that runs them on the bus."""
