"""Adapting a bundle to a lab's set-up from its unlabelled scans (`spinefuse train adapt`).

The force along the spine comes from the probe's contact with the back, not from the image: a new probe,
scanner, depth or frame grabber changes what the frame CNN sees and leaves the force signal as it was. So
where the force-only localiser is sure of the levels, its levels can label the lab's own frames:

1. **pseudo-labels.** Every recording goes through `analyze` (`analyze_session` with the source bundle and
   `train.heldout.PIPELINE_OPTIONS`, its defaults). A recording is *pseudo-labelled* when its force signal
   passes the vertebral-pattern check, the force-only localiser ran, found at least
   `AdaptConfig.min_levels` levels and abstained on none. Its frames are then classed vertebra / gap from
   those levels' extents along the scan [mm], as training classes frames from level labels
   (`train.data.frame_classes`: inside a level vertebra, between the first and last level gap, frames
   within `margin_mm` of a boundary, over the sacrum or past the last level left out), after the frame
   preparation `analyze` applies before scoring (`models.frame_region`). Every other recording is left
   out with the reason. Labels a recording may carry are never used; when present, how many of them the
   force levels got right is recorded (`own_labels`), for the reader only.
2. **split** of the pseudo-labelled recordings by subject (metadata `subject_id`; by recording when they
   come from one subject): about `val_fraction` of the subjects (at least one) validate, the others
   adapt, drawn with `seed`.
3. **frame CNN** fine-tuned from the source bundle's weights on the adaptation frames (class-balanced,
   `train.cnn.train_model` with `init`), its epoch chosen on its agreement with the validation frames'
   pseudo-labels.
4. **US-only localiser** (when `localiser_epochs` > 0) fine-tuned from the source bundle's on the US
   signals the adapted CNN makes of the adaptation recordings, the force levels as its labels
   (`train.fusion.train_fusion` with `init`), its epoch chosen on the validation recordings. The force
   localiser (the teacher), the fusion networks and the fusion design stay the source bundle's.
5. **choice on the validation recordings** among `source` (the bundle as given), `frame CNN` (the adapted
   CNN, the source localisers) and `frame CNN + US localiser`. Each candidate runs through `analyze` on
   every validation recording; a candidate whose fusion agrees with the force pseudo-labels on fewer
   levels than the source's is not eligible; among the others the best by, in order: US-only levels
   agreeing with the force pseudo-labels (IoU > 0.5, abstained = not agreeing), validation recordings
   whose US signal passes the signal check, frame agreement with the pseudo-labels (higher by more than
   the binomial standard error √(p(1 − p)/n) on the n validation frames). A candidate that changes more
   replaces a simpler one only when strictly better (`CHOICE_RULE`). Frame agreement is measured on the
   frames that chose the adapted CNN's epoch, so it favours that CNN a little: it only breaks ties of the
   first two. The figures are agreement with force, not accuracy: no labels were used, and a labelled
   test of the result remains to be done before it is relied on.

Refused with `ConfigError` (the reason per recording) when the force is not informative on enough
recordings: fewer than two pseudo-labelled subjects (or recordings of one subject) leave nothing to adapt
on or nothing to validate with.

The output is a bundle as `train bundle` writes it: the work lives in `.<out>.building/` beside the target
with its `stages.json` (`train.bundle` stages: a rerun with the same source bundle, recordings and recipe
skips the finished stages, the CNN run resumes inside its epoch loop) and replaces `out` whole
(`fsutil.swap_folder`) only when complete, and only when `out` is absent or a bundle
(`fusion.bundle.check_bundle_target`). bundle.json keeps the source's signal settings, trained ranges (the
localisers' training ranges) and fusion design; `trained_on` records the source, every recording with its
role or the reason it was left out, each stage, the candidates' validation figures and the choice. An
int8 model of the source's frame CNN is not carried over (quantise the result again).

In modules: `config` (the recipe), `pseudo_labels` (steps 1 and 2), `fine_tune` (steps 3 and 4), `choice`
(step 5), `write` (the adapted bundle folder) and `run` (`adapt_bundle`: the stages, resumable, and the swap
into `out`).
"""
