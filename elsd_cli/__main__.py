from elsd_cli.app import main

main()
