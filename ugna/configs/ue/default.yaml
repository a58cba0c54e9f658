# The UE network's default: exactly the UEConfig defaults (ugna/ue/config.py): 5 epochs over the
# real training frames (about 20 s for the default world's 280 frames at 48x64, about a minute
# at 96x128, ResNet-18 trunk, 2 CPU cores).
