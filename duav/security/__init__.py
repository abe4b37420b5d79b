"""Who may reach the graph and what they may do: roles, credentials, certificates, Zenoh ACL.

This package builds configuration (plain dicts and files); it never imports Zenoh
(only :mod:`duav.runtime` does).  ``python -m duav.security init`` creates the
credentials and certificates outside the repository; the launcher turns a graph's
``security:`` section into the router's and the nodes' Zenoh configuration
(:func:`duav.security.policy.build_session_configs`).  See docs/security.md.
"""

from duav.security.policy import ROLE_KINDS, SecurityError, SecuritySpec

__all__ = ["ROLE_KINDS", "SecurityError", "SecuritySpec"]
