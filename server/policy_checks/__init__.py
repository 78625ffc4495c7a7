"""Policy checks: BC-RNN trained on a selection (an export's demos, or a ranking's top K), rolled out in robosuite,
its success rate with a 95% interval; the job itself is `server/jobs/kinds/policy.py`."""
