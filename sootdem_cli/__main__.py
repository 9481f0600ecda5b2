from sootdem_cli.cli import main

main()
