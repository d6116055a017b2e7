"""Who may do what on the bus: one table of roles, rendered as the router's Zenoh access-control policy.

    acl = access_control()             # the ``access_control`` section of the router's configuration
    render_acl()                       # the same as the text of deploy/acl.json5 (checked by a unit test)

Each role is a Zenoh username. The router denies by default; a role may put, subscribe, serve (declare a
queryable and reply) and query only on the key expressions of its row, and declare only its own liveliness
token. The rows are README "The bus" table's. Every role may watch the liveliness tokens (launchers and episode
runners wait for services) and nothing else by default.

The ``router`` role is another router linked to this one (README "Two hosts"): the link carries everything,
because each router enforces the rules on its own clients, on their way in and out.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

from shared import keys

_ANY = keys.ANY_ROBOT
POSES = keys.pose_key(_ANY)
COMMANDS = keys.cmd_key(_ANY)
EVENTS = keys.events_key(_ANY)
BELIEFS = keys.belief_key(_ANY)
RESETS = keys.reset_key(_ANY)
EPISODES = keys.episode_key(_ANY)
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

    @property
    def token(self) -> str:
        """The liveliness token every role may declare: ``mimic/*/alive/<role>``."""
        return keys.alive_key(_ANY, self.name)

    @property
    def stats(self) -> str:
        """The stats queryable the role may serve: ``mimic/*/stats/<role>``."""
        return keys.stats_key(_ANY, self.name)


#: every role, by name; services run as the role of their own name, the ``mimic`` commands as ``experiment``
ROLES: dict[str, Role] = {role.name: role for role in (
    Role("plant", puts=(POSES, EVENTS), subscribes=(COMMANDS,), serves=(RESETS, EPISODES, COURSES)),
    Role("teleop", puts=(COMMANDS,), subscribes=(POSES, EVENTS), queries=(RESETS,)),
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
    # a read-only observer (the live view)
    Role("view", subscribes=(POSES, EVENTS, COMMANDS, BELIEFS)),
    Role("router", relay=True),
)}

#: the subject of a linked router known by its certificate (common name ``router``) rather than a login
ROUTER_CERTIFICATE = "router-certificate"
#: subscription key expressions that only widen what a process asks for; data reaches it on its other keys only
_DECLARE_ONLY = frozenset({f"{keys.ROOT}/*/**", f"{keys.ROOT}/**"})


def _rule(rule_id: str, messages: list[str], flow: str, key_exprs: list[str]) -> dict:
    return {"id": rule_id, "permission": "allow", "messages": messages, "flows": [flow], "key_exprs": key_exprs}


def _rules_of(role: Role) -> list[dict]:
    name = role.name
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


def access_control() -> dict:
    """The router's ``access_control`` configuration: default deny, one subject and one policy per role."""
    common = [
        _rule("any:watch-alive", ["liveliness_query", "declare_liveliness_subscriber"], "ingress", [ALIVE]),
        _rule("any:see-alive", ["liveliness_token", "reply"], "egress", [ALIVE]),
        # a publisher sends only while it knows of a matching subscriber, a querier asks only a queryable it knows
        # of: every process sees the declarations (their key expressions, no data); what data it may send or
        # receive is the rules' above
        _rule("any:see-declarations", ["declare_subscriber", "declare_queryable"], "egress", ["**"]),
    ]
    rules, policies = list(common), []
    for role in ROLES.values():
        own = _rules_of(role)
        rules += own
        policies.append({"id": role.name, "subjects": [role.name],
                         "rules": [rule["id"] for rule in common + own]})
    subjects = [{"id": name, "usernames": [name]} for name in ROLES]
    # the router a linked router opened its link to logs in to nobody: it is known by its TLS certificate
    subjects.append({"id": ROUTER_CERTIFICATE, "cert_common_names": ["router"]})
    for policy in policies:
        if ROLES[policy["id"]].relay:
            policy["subjects"].append(ROUTER_CERTIFICATE)
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def render_acl() -> str:
    """deploy/acl.json5: the access-control section as the router loads it."""
    header = ("// mimic's Zenoh access control (the router's `access_control` section); default deny.\n"
              "// Generated from services/security/roles.py: `mimic secrets --print-acl > deploy/acl.json5`; do not edit.\n")
    return header + json.dumps(access_control(), indent=1) + "\n"
