from aac_torch.cli import main

main()
