"""A model bundle on randomisation families its training never used: Table IV per family, SIMULATED.

For each family (`spinefuse.sim.families`) a small held-out cohort is simulated (Dataset-2-like: one scan
per subject at the paper's optimal parameters, `protocol.is_optimal`), every session is analysed with the
bundle (`analyze.analyze_session`) and scored against its labels as Table IV scores (`evaluate.levels`):
levels correctly classified (IoU > 0.5) out of the labelled ones, distance mean ± std [mm] over the
predicted labelled levels. A method that did not run, or abstained as a whole, counts its session's
labelled levels as not predicted.

Beside Table IV, per family and method, whatever the analysis result carries about knowing when it does not
know, each read with `getattr` so that a result without the field is reported as not available ('n/a'),
never as zero:

* `MethodResult.abstained` — the method declined the session (its signal carried no vertebral pattern);
* `LevelResult.abstained` — a reported level whose calibrated confidence is below the threshold;
* `MethodResult.raw_scores` — the scores of the raw per-sample argmax, before constrained decoding;
* `signals.force.convention` — the force sign convention decided for the recording (against the truth the
  simulator recorded, `extra.randomisation.contact.reports`);
* `Analysis.signal_quality` — the vertebral-pattern check of each signal.

`LevelResult.confidence` is always there: a reported labelled level is **low-confidence** below
`low_confidence` (default 0.5), and **confidently wrong** when it is not correct, not abstained and at or
above that confidence.

Every figure and sentence of the report is computed from the outcomes; nothing is written in advance.

The study in modules: `outcomes` (one analysed session, read from its analysis result), `study` (the study
record, its counts and the findings computed from them), `claims` (fusion against each single modality,
paired over subjects), `report` (the Markdown report and its JSON) and `run` (simulating each family's
held-out cohort and analysing it).
"""
