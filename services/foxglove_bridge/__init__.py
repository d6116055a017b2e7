"""The bus live in Foxglove: a Foxglove WebSocket server (the foxglove-sdk's) carrying a recording's channels."""
