"""fluidbench: "Fluid Simulation on Mobile GPU" (Das & Jangley 2016) as a benchmark suite."""
