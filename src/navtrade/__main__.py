from navtrade.cli import main

main()
