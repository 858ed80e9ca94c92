"""The application around the node packages, one subpackage per layer (docs/architecture.md).

Bottom to top: ``config`` and ``wire`` (scenarios, run configuration, messages, keys), ``channel``
(the channel model), ``transport`` (Zenoh: session, event loop, wiring), the node packages
``agent``, ``world`` and ``coordinator`` beside this one, then ``trace``, ``sim``, ``analysis``
and ``cli``. A module imports only from its own layer or below; ``lint-imports`` checks it.
"""

__version__ = "0.1.0"
