"""kinegrasp: batch synthesis of feasible and prehensile precision grasps.

Implements the kinestatic formulation of Rosales, Suárez, Gabiccini and Bicchi,
"On the Synthesis of Feasible and Prehensile Robotic Grasps" (ICRA 2012).
"""

__version__ = "0.1.0"
