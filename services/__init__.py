"""mimic's processes and command-line tools: thin adapters around ``shared``."""
