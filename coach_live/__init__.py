"""coach_live: live coaching from motion capture.

Shows an athlete, while they move, where and when their motion departs from an expert's.
Layers (each imports only those below it): ``model`` → ``io``/``markersets``/``normalize``/``wire``
→ ``engine`` → ``runtime`` → ``drivers``/``simulators``/``viewer``/``inertial`` → ``cli``.
"""

__version__ = "0.1.0"
