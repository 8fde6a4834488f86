"""Layer 1, the results as data: per-point status codes, a two-image displacement :class:`Field`
and a tracked sequence :class:`Track`. Plain containers; they compute nothing but views."""
