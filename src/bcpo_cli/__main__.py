from bcpo_cli.cli import main

main()
