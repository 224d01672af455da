"""navapp: navigation for MRI-guided robotic needle insertion.

Floors (imports only point down): ``geometry``, ``igtl`` (1); ``imaging``,
``sequence``, ``planning``, ``robot`` (2); ``tracking``, ``scanner``, ``scene``,
``session`` (3); ``ui`` (4); ``cli`` and ``commands`` (5).
"""

__version__ = "0.1.0"
