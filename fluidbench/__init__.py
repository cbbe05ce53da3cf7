"""fluidbench: "Fluid Simulation on Mobile GPU" (Das & Jangley 2016) as a benchmark suite."""

__version__ = "0.1.0"
