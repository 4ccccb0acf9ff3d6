# An existing Ray cluster. "auto" finds it from RAY_ADDRESS (set inside `ray job submit` jobs)
# or a local head; pass ray.address=HOST:PORT otherwise (then export RAY_AUTH_MODE=token and the
# token; see docs/usage.md).
mode: cluster
address: auto
