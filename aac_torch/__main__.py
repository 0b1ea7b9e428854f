from aac_torch.launch import main

main()
