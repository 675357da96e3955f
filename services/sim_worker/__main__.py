from services.sim_worker.worker import main

main()
