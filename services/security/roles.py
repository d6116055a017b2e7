"""Who may do what on the bus: one table of roles, rendered as the router's Zenoh access-control policy.

    acl = access_control()             # the ``access_control`` section of the router's configuration
    render_acl()                       # the same as the text of deploy/acl.json5 (checked by a unit test)

Each role is a Zenoh username. The router denies by default; a role may put, subscribe, serve (declare a
queryable and reply) and query only on the key expressions of its row, and declare only its own liveliness
token. The rows are README "The bus" table's. Every role may watch the liveliness tokens (launchers and episode
runners wait for services) and nothing else by default.

The ``plant`` and ``teleop`` roles log in once per robot (``plant-hex1``, ``teleop-hex1``, see ``identity``):
each login's rows name its own robot's keys only (``mimic/hex1/...``, never ``mimic/*/...``), so the credentials
of one robot's plant cannot publish a pose or an outcome for another robot, nor its teleop command one.

The ``router`` role is another router linked to this one (README "Two hosts"): the link carries everything,
because each router enforces the rules on its own clients, on their way in and out.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterable
from dataclasses import dataclass

from shared import keys

_ANY = keys.ANY_ROBOT
POSES = keys.pose_key(_ANY)
COMMANDS = keys.cmd_key(_ANY)
EVENTS = keys.events_key(_ANY)
BELIEFS = keys.belief_key(_ANY)
RESETS = keys.reset_key(_ANY)
EPISODES = keys.episode_key(_ANY)
HISTORY = keys.history_key(_ANY)
COURSES = keys.course_key(_ANY)
ALIVE = keys.alive_key(_ANY, "*")
STATS = keys.stats_key(_ANY, "*")
WORKERS = keys.worker_key("*")
#: every message kind Zenoh's access control tells apart
ALL_MESSAGES = ["put", "delete", "declare_subscriber", "declare_queryable", "query", "reply", "liveliness_token",
                "liveliness_query", "declare_liveliness_subscriber"]


@dataclass(frozen=True)
class Role:
    """What one kind of process may do on the bus (key expressions, ``*`` for any robot)."""

    name: str
    puts: tuple[str, ...] = ()
    subscribes: tuple[str, ...] = ()
    serves: tuple[str, ...] = ()
    queries: tuple[str, ...] = ()
    #: liveliness tokens it may declare besides its own ``token`` (a policy worker's fleet token)
    tokens: tuple[str, ...] = ()
    #: liveliness tokens it may watch besides every service's ``mimic/*/alive/*``
    watches: tuple[str, ...] = ()
    #: a linked router: allowed everything (see the module docstring)
    relay: bool = False
    #: one login per robot (``identity``), each allowed its own robot's keys only
    per_robot: bool = False
    #: the robot whose keys the rows name (``*``: any robot's)
    robot: str = _ANY

    @property
    def token(self) -> str:
        """The liveliness token every role may declare: ``mimic/<robot>/alive/<role>``."""
        return keys.alive_key(self.robot, self.name)

    @property
    def stats(self) -> str:
        """The stats queryable the role may serve: ``mimic/<robot>/stats/<role>``."""
        return keys.stats_key(self.robot, self.name)

    @property
    def username(self) -> str:
        return self.name if self.robot == _ANY else identity(self.name, self.robot)

    def of_robot(self, robot: str) -> Role:
        """This role's rows narrowed to ``robot``'s keys (every key expression naming any robot)."""
        robot = keys.validate_robot(robot)
        any_robot, own = f"{keys.ROOT}/{_ANY}/", f"{keys.ROOT}/{robot}/"

        def narrow(exprs: tuple[str, ...]) -> tuple[str, ...]:
            return tuple(own + expr.removeprefix(any_robot) if expr.startswith(any_robot) else expr
                         for expr in exprs)

        return dataclasses.replace(self, robot=robot, puts=narrow(self.puts), subscribes=narrow(self.subscribes),
                                   serves=narrow(self.serves), queries=narrow(self.queries),
                                   tokens=narrow(self.tokens), watches=narrow(self.watches))


#: every role, by name; services run as the role of their own name, the ``mimic`` commands as ``experiment``
ROLES: dict[str, Role] = {role.name: role for role in (
    Role("plant", puts=(POSES, EVENTS), subscribes=(COMMANDS,), serves=(RESETS, EPISODES, HISTORY, COURSES),
         per_robot=True),
    Role("teleop", puts=(COMMANDS,), subscribes=(POSES, EVENTS), queries=(RESETS,), per_robot=True),
    # the logger subscribes to its robot's whole subtree; the router forwards only these keys to it
    Role("logger", subscribes=(POSES, EVENTS, COMMANDS, BELIEFS, f"{keys.ROOT}/*/**"), serves=(keys.DEMOS_KEY,)),
    # the trainer also asks the loggers whether they could write (GET /v1/demos says when one could not)
    Role("trainer", puts=(keys.MODELS_PATTERN,), serves=(keys.MODELS_PATTERN,),
         queries=(keys.stats_key(_ANY, "logger"),)),
    # the policy subscribes to ``mimic/**`` (models under their own cap); the router forwards only these keys.
    # It asks the plants for the running episode (a restart mid-episode) and for their course's map (step guard)
    # a policy worker (README "The bus") declares its fleet token and watches the other workers'
    Role("policy", puts=(COMMANDS, BELIEFS), subscribes=(keys.MODELS_PATTERN, POSES, EVENTS, f"{keys.ROOT}/**"),
         queries=(keys.MODELS_PATTERN, EPISODES, COURSES), tokens=(WORKERS,), watches=(WORKERS,)),
    # record / train / evaluate: starts episodes and watches them, never commands a robot or publishes a model
    Role("experiment", subscribes=(POSES, EVENTS, COMMANDS, BELIEFS, f"{keys.ROOT}/*/**"),
         queries=(RESETS, keys.DEMOS_KEY, STATS)),
    # a read-only observer (the live view, the Foxglove bridge): it asks the plants for the running episode so far
    # (a view restarted mid-episode) and the bridge declares its token (``mimic up`` waits for it)
    Role("view", subscribes=(POSES, EVENTS, COMMANDS, BELIEFS), queries=(EPISODES, HISTORY),
         tokens=(keys.alive_key(_ANY, "foxglove_bridge"),)),
    Role("router", relay=True),
)}

#: the robots of docker-compose.yml (hex1 demonstrates, hex2 imitates, hex3 is the two-hosts profile's): what
#: ``mimic secrets`` makes logins for unless told otherwise, and the robots of deploy/acl.json5
DEFAULT_ROBOTS = ("hex1", "hex2", "hex3")


def identity(role: str, robot: str | None = None) -> str:
    """The login of a process of ``role`` (on ``robot``, for the roles with one login per robot): ``plant-hex1``,
    ``teleop-hex1``; the role's name for every other role. ``ValueError`` for an unknown role, or a per-robot role
    without its robot."""
    if role not in ROLES:
        raise ValueError(f"unknown role {role!r}: expected one of {sorted(ROLES)}")
    if not ROLES[role].per_robot:
        return role
    if robot is None:
        raise ValueError(f"the {role} role logs in once per robot: name the robot")
    return f"{role}-{keys.validate_robot(robot)}"


def identities(robots: Iterable[str]) -> list[str]:
    """Every login of a deployment of ``robots``: the per-robot roles' once per robot, every other role once."""
    robots = list(dict.fromkeys(robots))
    return [identity(role.name, robot) for role in ROLES.values() for robot in (robots if role.per_robot else [None])]


def robots_of(usernames: Iterable[str]) -> list[str]:
    """The robots whose plant has a login among ``usernames`` (a user dictionary's), in order."""
    return [name.removeprefix("plant-") for name in usernames if name.startswith("plant-")]


#: the subject of a linked router known by its certificate (common name ``router``) rather than a login
ROUTER_CERTIFICATE = "router-certificate"
#: subscription key expressions that only widen what a process asks for; data reaches it on its other keys only
_DECLARE_ONLY = frozenset({f"{keys.ROOT}/*/**", f"{keys.ROOT}/**"})


def _rule(rule_id: str, messages: list[str], flow: str, key_exprs: list[str]) -> dict:
    return {"id": rule_id, "permission": "allow", "messages": messages, "flows": [flow], "key_exprs": key_exprs}


def _rules_of(role: Role) -> list[dict]:
    name = role.username
    if role.relay:
        return [_rule(f"{name}:relay-{flow}", ALL_MESSAGES, flow, ["**"]) for flow in ("ingress", "egress")]
    delivered = [key for key in role.subscribes if key not in _DECLARE_ONLY]
    rules = [
        _rule(f"{name}:token", ["liveliness_token"], "ingress", [role.token, *role.tokens]),
        _rule(f"{name}:stats", ["declare_queryable", "reply"], "ingress", [role.stats]),
        _rule(f"{name}:stats-asked", ["query"], "egress", [role.stats]),
    ]
    if role.puts:
        rules.append(_rule(f"{name}:put", ["put"], "ingress", list(role.puts)))
    if role.subscribes:
        rules.append(_rule(f"{name}:subscribe", ["declare_subscriber"], "ingress", list(role.subscribes)))
    if delivered:
        rules.append(_rule(f"{name}:receive", ["put"], "egress", delivered))
    if role.serves:
        rules.append(_rule(f"{name}:serve", ["declare_queryable", "reply"], "ingress", list(role.serves)))
        rules.append(_rule(f"{name}:asked", ["query"], "egress", list(role.serves)))
    if role.queries:
        rules.append(_rule(f"{name}:query", ["query"], "ingress", list(role.queries)))
        rules.append(_rule(f"{name}:answered", ["reply"], "egress", list(role.queries)))
    if role.watches:
        rules.append(_rule(f"{name}:watch", ["liveliness_query", "declare_liveliness_subscriber"], "ingress",
                           list(role.watches)))
        rules.append(_rule(f"{name}:see-watched", ["liveliness_token", "reply"], "egress", list(role.watches)))
    return rules


def access_control(robots: Iterable[str] = DEFAULT_ROBOTS) -> dict:
    """The router's ``access_control`` configuration: default deny, one subject and one policy per login (the
    per-robot roles' once per robot of ``robots``, narrowed to its keys)."""
    common = [
        _rule("any:watch-alive", ["liveliness_query", "declare_liveliness_subscriber"], "ingress", [ALIVE]),
        _rule("any:see-alive", ["liveliness_token", "reply"], "egress", [ALIVE]),
        # a publisher sends only while it knows of a matching subscriber, a querier asks only a queryable it knows
        # of: every process sees the declarations (their key expressions, no data); what data it may send or
        # receive is the rules' above
        _rule("any:see-declarations", ["declare_subscriber", "declare_queryable"], "egress", ["**"]),
    ]
    robots = list(dict.fromkeys(robots))
    logins = [role.of_robot(robot) for role in ROLES.values() for robot in (robots if role.per_robot else [])]
    logins += [role for role in ROLES.values() if not role.per_robot]
    logins.sort(key=lambda login: list(ROLES).index(login.name))
    rules, policies = list(common), []
    for login in logins:
        own = _rules_of(login)
        rules += own
        policies.append({"id": login.username, "subjects": [login.username],
                         "rules": [rule["id"] for rule in common + own]})
    subjects = [{"id": login.username, "usernames": [login.username]} for login in logins]
    # the router a linked router opened its link to logs in to nobody: it is known by its TLS certificate
    subjects.append({"id": ROUTER_CERTIFICATE, "cert_common_names": ["router"]})
    for policy in policies:
        if policy["id"] in ROLES and ROLES[policy["id"]].relay:
            policy["subjects"].append(ROUTER_CERTIFICATE)
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def render_acl(robots: Iterable[str] = DEFAULT_ROBOTS) -> str:
    """The access-control section as the router loads it (deploy/acl.json5: for ``DEFAULT_ROBOTS``)."""
    robots = list(dict.fromkeys(robots))
    header = ("// mimic's Zenoh access control (the router's `access_control` section); default deny.\n"
              f"// Generated from services/security/roles.py for robots {', '.join(robots)}:\n"
              "// `mimic secrets --print-acl [--robots ...]`; do not edit.\n")
    return header + json.dumps(access_control(robots), indent=1) + "\n"
