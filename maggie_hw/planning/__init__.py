"""Planning in the simulator for the ``model-based`` learner: estimate the world's numbers
from experience (``estimate``), plan on them (``planner``), and the policies by name
(``policies``), the paper's and ours alike."""
