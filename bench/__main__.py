import sys

from cosim.bench import main

sys.exit(main())
