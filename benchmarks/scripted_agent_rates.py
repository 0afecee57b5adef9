"""The scripted agent's success rates: ``agent_rates.py --agent scripted`` (its old name).

python benchmarks/scripted_agent_rates.py [agent_rates.py's options]
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from agent_rates import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(["--agent", "scripted", *sys.argv[1:]]))
