# The UE network's default: exactly the UEConfig defaults (ugna/ue/config.py), sized so that
# training on the default embedded world (280 real training frames, 96x128, ResNet-18 trunk)
# takes about two minutes on 2 CPU cores.
