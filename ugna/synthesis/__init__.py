"""What is synthesised during training and how the data are organised (the paper's III-C, III-D,
IV-B); see the layer map in `ugna`.

Owns: `config` (SynthesisConfig, CandidateConfig; the paradigm / organisation / selection
names), `organisation` (regular | ugna | ugna-literal: who is query, who is database, which
pairs are excluded, in whose appearance views are drawn), `paradigms` (regular, yu, zhou, chen,
feldmann, ugna: which views to make and when), `candidates` (poses around a failure), `views`
(the run's store of synthetic views overlaid on the dataset).
Imports `ugna.vpr`, `ugna.ue`, `ugna.render`, `ugna.data`; never `ugna.run`.
"""
