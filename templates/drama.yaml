# DRAMA questions, verbatim from the WiseAD paper (arXiv 2412.09951).
# Answers are the release's own text (Caption / Suggestions (to the ego car)), trimmed only.
source: drama
templates:
  risk:
    id: drama.risk
    version: 1
    question: "What is the potential risk in the current scenario?"
    answer_field: Caption
  suggestion:
    id: drama.suggestion
    version: 1
    question: "What is the suggested next action?"
    answer_field: "Suggestions (to the ego car)"
