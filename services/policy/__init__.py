"""Imitation policies (particle filter, KNN, GMM, behaviour cloning) and the process that runs them on the bus."""
