"""Bearer tokens and roles: `admin` does everything, `labeler` reads and labels."""
