"""roa: upper bounds on the radius of attraction of equilibria of delay differential equations.

The method is that of Scholl, Hagenmeyer and Groell, "Norm-based domains of attraction"
(see docs/ and the paper's labels cited in every module docstring).
"""

__version__ = "0.1.0"
