# LingoQA: questions and answers are the release's own (native); these entries only name them.
source: lingoqa
templates:
  action:
    id: lingoqa.action
    version: 1
    question: "{question}"
  scenery:
    id: lingoqa.scenery
    version: 1
    question: "{question}"
  eval:
    id: lingoqa.eval
    version: 1
    question: "{question}"
