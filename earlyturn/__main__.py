from earlyturn.cli import main

main()
