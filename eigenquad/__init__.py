"""The ``eigenquad`` command and what orchestrates both processes: the in-process loop (``sim``),
``fly``, ``replay``, campaigns, metrics and benchmarks.  The top layer: it imports the shared
ground (``eigenquad_core``), the mixer, the companion and the plant; none of them imports it."""
