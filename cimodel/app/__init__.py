"""``cimodel teach``: a local web app where a person demonstrates gestures (and words), the learner answers
with Algorithm 1 (RBCIL) and the person rewards or punishes it, with the Nao right arm performing the answer.

Rooms:

* :mod:`cimodel.app.perception` — request payloads (pointer strokes, WAV uploads) -> perception sequences,
  with the size limits; no web framework needed.
* :mod:`cimodel.app.performance` — what the robot performs: a concept's regenerated path, the arm's joint
  trajectory from the robot IK (:mod:`robot`), thumbnails.
* :mod:`cimodel.app.session` — one teaching session: the learner(s), Algorithm 1 across requests, naming,
  recognise-only, save/load; every update under one lock, memory unchanged on any error.
* :mod:`cimodel.app.server` — the FastAPI face (needs the ``[app]`` extra) and the static page.
"""

from cimodel.app.session import SessionError, TeachingSession

__all__ = ["TeachingSession", "SessionError"]
