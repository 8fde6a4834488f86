"""Layer 4, the application: run configurations (``run_config``), the command line (``cli``),
HTML reports and plots (``report``, ``plots``) and the built-in demo (``demo``)."""
