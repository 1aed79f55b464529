"""The simulated fleet: a procedural multi-session city with poles, scanned by a ray-cast LiDAR, with exact
ground truth. ``simulate(config, out)`` writes a data set; ``load_dataset(path)`` reads it back."""

from poleimage.sim.config import SimConfig
from poleimage.sim.dataset import Dataset, GTPole, SessionData, Visible, load_dataset, simulate
from poleimage.sim.sessions import Change

__all__ = ["Change", "Dataset", "GTPole", "SessionData", "SimConfig", "Visible", "load_dataset", "simulate"]
