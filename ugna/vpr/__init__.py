"""Visual place recognition: networks, triplet training with mining, Recall@N evaluation.

Owns: the CNN trunks (`backbones`: ResNet-18/50 with torchvision's module names, a small CNN),
the aggregators (`aggregators`: MixVPR, EigenPlaces, CricaVPR), the network (`model`:
trunk -> feature map -> aggregator -> L2-normalised descriptor), frames as network inputs and
their one normalisation (`data`), the descriptor cache, triplet mining and failure detection
(`mining`), one training epoch (`epoch`), checkpoint files (`checkpoint`), the seam a paradigm
plugs into (`hooks`: `EpochHooks`, `TrainContext`, `TrainingSets`), Recall@N evaluation and its
JSON / PNG (`evaluate`), and the network / training configuration (`config`, presets in
``configs/vpr/<network>.yaml``).
Does not own: the run (its configuration, directory, loop and resume: `ugna.run`), ground-truth
positives (`ugna.data.positives`), the Recall@N formula (`ugna.metrics`), training paradigms
and data organisations (`ugna.synthesis`, which plug in through `ugna.vpr.hooks.EpochHooks`),
the uncertainty network (`ugna.ue`) and rendering; it imports none of them.

Importing this package imports nothing heavy; the sub-modules import torch and faiss.
"""
