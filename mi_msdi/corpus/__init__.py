"""Data ingestion for the motion prior: packaged mocap (DeepMimic clips, bvhtools and CMU BVH,
anny's walk cycle) read (:mod:`.sources`, :mod:`.mpfb`), retargeted to the body
(:mod:`.retarget`), labelled, augmented and written as a HumanML3D-feature corpus
(:mod:`.build`, ``mi-msdi build-corpus``). Provenance and licences: DATA.md."""
