"""The live view: a web page on loopback drawing every robot, its trail, the filter's belief and the outcomes."""
