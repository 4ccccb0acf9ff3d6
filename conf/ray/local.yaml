# Embedded local Ray runtime (ray.init() on loopback; token auth on by Ray's default).
mode: local
address: ""
# false: no metrics recorded and the agent's process sampling once a minute (nothing shows them without a
# dashboard; docs/fleet.md, "Overhead"). true: Ray's defaults.
local_metrics: false
