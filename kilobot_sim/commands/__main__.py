"""`python -m kilobot_sim.commands`: the kilobot-swarm command."""
import sys

from kilobot_sim.commands.main import main

sys.exit(main())
