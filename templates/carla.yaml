# CARLA planning text, verbatim from the WiseAD paper (arXiv 2412.09951), SOURCES.md section 3.4.
# {target} is "(x, y)"; {waypoints} is five "(x, y)" pairs joined by ", " (one decimal each).
source: carla
templates:
  planning:
    id: carla.planning
    version: 1
    question: "Your target waypoint is {target}, what are the next five passing waypoints?"
    answer: "The next five passing waypoints are {waypoints}."
    # Prepended to the question at inference only; not part of the training text.
    inference_prefix: "Pay attention to your surroundings and do not violate traffic rules."
