"""The project's measurements in simulation: `v2f eval policy`, `v2f eval`, `v2f bench planner`,
`v2f sim check` (figures in docs/results.md)."""
