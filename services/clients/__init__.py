"""Clients of the running services, for the commands, the experiment and the tests: the bus side
(``services.clients.bus``: reset a robot, follow an episode, record demonstrations) and the trainer's REST API
(``services.clients.trainer``). They only use what the services publish or serve, never their files."""
