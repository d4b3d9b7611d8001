"""Upper bounds on sizes a user gives (flags, config values).

Beyond these a value is a typo, and acting on it would exhaust memory, crash a runtime or run
for days before any error. The module imports nothing, so the CLI's option declarations can
use the bounds without loading the config machinery at start-up.
"""

MAX_STEPS_PER_ITERATION = 10**8
MAX_ITERATIONS = 10**7  # 50x the longest paper run (stump tracks' ~2,000 50-episode iterations)
MAX_N_ENVS = 2**16
# More evaluation episodes than this hold more results than a laptop has memory for.
MAX_EVAL_EPISODES = 1_000_000
# A video's frames are kept in memory until it is written.
MAX_VIDEO_EPISODES = 10_000
# More OpenMP threads than this crash inside the runtime (a segfault, not an error).
MAX_THREADS = 1024
