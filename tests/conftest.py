import os
import sys
import tempfile

import jax

# Tests import their shared fixtures (e.g. the toy env) as plain modules.
sys.path.insert(0, os.path.dirname(__file__))

# Many tests build the same programs again (a new Trainer jits new closures over the same
# computation): a compilation cache, fresh for each test run, compiles each program once.
jax.config.update("jax_compilation_cache_dir", tempfile.mkdtemp(prefix="g2p-jax-xla-"))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
