"""The `imrisk` command line (placeholder until the foundation lands)."""
def main(argv=None) -> int:
    print("imrisk")
    return 0
