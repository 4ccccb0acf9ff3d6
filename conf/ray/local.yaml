# Embedded local Ray runtime (ray.init() on loopback; token auth on by Ray's default).
mode: local
address: ""
