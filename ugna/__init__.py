"""ugna: uncertainty-guided view synthesis for visual place recognition.

Layers, top to bottom; a module imports only from its own layer or the layers below it
(``tests/test_layers.py`` checks every import of every module, lazy ones included):

=================  ===============================================================================
``cli``            parses, builds configs, calls one library function; every list of names it
                   offers comes from the registry that defines them (`registry.Registry`)
``run/``           one training run and grids of them: `run.config.RunConfig` (composition of the
                   configs below, presets, the saved ``config.yaml``), `run.session` (a run set
                   up once: lock, input checks, renderer, paradigm), `run.loop` (`Trainer`: the
                   epoch loop, early stopping, checkpoints, exact resume; the run directory's
                   lock), `run.pipeline` (``ugna train``: session -> trainer -> report),
                   `run.evaluate` (``ugna eval``), `run.experiment` (``ugna experiment``)
``synthesis/``     what is synthesised and how it is organised: `synthesis.config`, the data
                   organisations (`synthesis.organisation`), the paradigms (`synthesis.paradigms`),
                   candidate poses (`synthesis.candidates`), the run's view store
                   (`synthesis.views`)
``ue/``            the uncertainty network, its self-supervised training, candidate scoring
``vpr/``           networks, mining, one epoch, recall evaluation, the seam a paradigm plugs into
                   (`vpr.hooks`); knows no run, paradigm, UE or renderer
``render``,        the renderer interface and registry (`render`), ``ugna psnr`` (`render_eval`),
``render_eval``,   tables and figures (`report/`, formatting only); backends live in the
``report/``        top-level ``backends`` package and import only `render`, `cameras`, `data`
                   and the helpers below
``data/``          frames, the crash-safe frame store, locks, importers, the embedded world
``metrics``,       PSNR / SSIM / Recall@N (`metrics`); config presets and validation
``presets``,       (`presets`, presets in ``ugna/configs/``); camera conventions (`cameras`);
``cameras``,       torch devices and mixed precision (`devices`: the one reader of a
``devices``,       ``--device`` option); the processes of a distributed run and their
``distributed``,   collectives (`distributed`: the one reader of RANK / WORLD_SIZE);
…                  off-screen GL (`gl`); `errors`; name -> factory registries (`registry`)
=================  ===============================================================================

Importing ``ugna`` stays light: no torch-heavy backend, pyrender or OpenGL is imported here.
"""
__version__ = "0.1.0"
