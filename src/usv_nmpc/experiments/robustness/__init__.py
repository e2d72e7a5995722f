"""The closed-loop robustness study over noise x latency x current: `stage` (the study stage, job settings,
cache), `grid` (axes, points), `job` (one point: data, training, flights), `stats` (paired seed statistics),
`tables` (table and reading), `figures`."""
