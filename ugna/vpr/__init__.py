"""Visual place recognition: networks, triplet training with mining, Recall@N evaluation.

Owns: the CNN trunks (`backbones`: ResNet-18/50 with torchvision's module names, a small CNN),
the aggregators (`aggregators`: MixVPR, EigenPlaces, CricaVPR), the network (`model`:
trunk -> feature map -> aggregator -> L2-normalised descriptor), frames as network inputs and
their one normalisation (`data`), the descriptor cache and triplet mining (`mining`), one training
epoch (`epoch`), the run loop with early stopping, checkpoints and exact resume (`train`,
`checkpoint`), the seam a paradigm plugs into (`hooks`: `EpochHooks`, `TrainContext`), Recall@N
evaluation and its JSON / PNG (`evaluate`), and the run configuration (`config`, presets in
``configs/vpr/<network>.yaml`` and ``configs/runs/``).
Does not own: ground-truth positives (`ugna.data.positives`), the Recall@N formula
(`ugna.metrics`), training paradigms (`ugna.paradigms`, which plug in through
`ugna.vpr.hooks.EpochHooks`), the uncertainty network (`ugna.ue`) and rendering.

Importing this package imports nothing heavy; the sub-modules import torch and faiss.
"""
